"""One seed in, one result out.

Every random draw of an episode comes from a named stream derived from the
episode's seed, so adding a new consumer of randomness never shifts the draws
of an existing one (camera noise stays the same when the lidar gets a stream).
"""

from __future__ import annotations

import zlib

import numpy as np


def stream(seed: int, name: str) -> np.random.Generator:
    """The generator for consumer ``name`` (``"camera"``, ``"lidar"``, ``"scenario"``, ...)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode())]))


def derive_seed(*parts: object) -> int:
    """A 31-bit seed from a campaign seed and an episode's identity (deterministic, order-sensitive)."""
    text = "\x1f".join(str(p) for p in parts)
    return zlib.crc32(text.encode()) & 0x7FFFFFFF
