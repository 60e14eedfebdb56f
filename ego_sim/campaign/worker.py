"""What runs inside a worker process: one episode in, one ``episodes.csv`` row out.

libsumo allows one simulation per process, so a process runs its episodes one after
another; the lock below keeps that true even when a Dask worker was started with
several threads.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from typing import TYPE_CHECKING

from ego_sim.result import EpisodeResult
from ego_sim.spec import EpisodeSpec

if TYPE_CHECKING:
    from collections.abc import Mapping

    from ego_sim.episode import Reuse
    from ego_sim.rulebook import Rulebook

Row = dict[str, object]

# Columns whose values depend on the machine and the load, not on the spec.
WALL_CLOCK_COLUMNS: tuple[str, ...] = ("wall_time_s", "timings_s")

_ONE_EPISODE_PER_PROCESS = threading.Lock()

_REUSE: list[Reuse] = []  # this process's world and sensors, kept from one episode to the next


def columns(label_keys: tuple[str, ...] = ("campaign", "episode_id", "repetition")) -> list[str]:
    """The ``episodes.csv`` header: labels, ``status``, every result field, ``error``, ``timings_s``."""
    result_keys = [k for k in _template().as_row() if k not in label_keys]
    return [*label_keys, "status", *result_keys, "error", "timings_s"]


def _template() -> EpisodeResult:
    return EpisodeResult.of(EpisodeSpec())


def result_row(result: EpisodeResult) -> Row:
    """The CSV row of a finished episode; an ``end_reason`` of ``error: ...`` marks it failed."""
    row = result.as_row()
    failed = str(result.end_reason).startswith("error")
    row["status"] = "failed" if failed else "ok"
    row["error"] = str(result.end_reason) if failed else ""
    row["timings_s"] = ";".join(f"{k}={v:.4f}" for k, v in sorted(result.timings_s.items()))
    return row


def failed_row(spec: EpisodeSpec, reason: str, wall_time_s: float = 0.0) -> Row:
    """The CSV row of an episode that raised, timed out or whose worker died."""
    result = EpisodeResult.of(spec, end_reason=f"error: {reason}", wall_time_s=wall_time_s)
    row = result_row(result)
    row["error"] = " ".join(reason.split())
    return row


def run_one(spec: EpisodeSpec) -> Row:
    """Run one episode with the real ``ego_sim.episode.run_episode``; never raises for the episode's sake."""
    with _ONE_EPISODE_PER_PROCESS:
        start = time.perf_counter()
        try:
            from ego_sim.episode import Reuse, run_episode

            if not _REUSE:
                _REUSE.append(Reuse())
            result = run_episode(spec, reuse=_REUSE[0])
        except Exception as exc:  # the campaign goes on; the reason is recorded in the row
            last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
            place = f" (at {last[0].filename.rsplit('/', 1)[-1]}:{last[0].lineno})" if last else ""
            return failed_row(spec, f"{type(exc).__name__}: {exc}{place}", time.perf_counter() - start)
        if not isinstance(result, EpisodeResult):
            return failed_row(spec, f"run_episode returned {type(result).__name__}, not EpisodeResult")
        if not result.labels:
            result.labels = dict(spec.labels)
        return result_row(result)


def close() -> None:
    """Free what this process kept for its next episode (the sensors' GL context)."""
    with _ONE_EPISODE_PER_PROCESS:
        if _REUSE:
            _REUSE.pop().close()


def solved_rulebooks() -> dict[tuple[object, ...], Rulebook]:
    """The rulebooks this process solved (a campaign's, up front), to hand to its workers; none when it
    has not run an episode's code."""
    episode = sys.modules.get("ego_sim.episode")
    return {} if episode is None else episode.solved_rulebooks()


def adopt_rulebooks(books: Mapping[tuple[object, ...], Rulebook]) -> None:
    """Take the campaign's solved rulebooks (:func:`solved_rulebooks` of the parent) for this process's episodes."""
    from ego_sim.episode import adopt_rulebooks

    adopt_rulebooks(books)
