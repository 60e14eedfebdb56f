"""CSV files of a campaign folder: written whole (a temporary file, then a rename), and an
``episodes.csv`` read strictly, as earlier versions left it (one line naming the bad line; a
duplicate or a cut row is never counted). A row is checked, wherever it comes from, by
:func:`check_row`: the report builds on its identity (the band names files).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import io
import math
import os
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, get_args

from ego_sim.errors import UserError
from ego_sim.result import EpisodeResult
from ego_sim.spec import ScenarioKind

# What a file must have to be read as an episodes.csv, and the values the report builds on
# (the band names files: confusion_<band>.csv).
REQUIRED_COLUMNS: tuple[str, ...] = ("episode_id", "status", "kind", "band", "seed", "end_reason")
STATUSES: tuple[str, ...] = ("ok", "failed")
KINDS: tuple[str, ...] = get_args(ScenarioKind)
BAND_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
"""A band's name, as campaign specs allow it (``ego_sim.campaign.spec``); the report names files with it."""

TextRow = dict[str, str]


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[IO[str]]:
    """Write ``path`` through a temporary file beside it, renamed over it once complete.

    A reader sees the old file or the new one, never a part; a kill leaves the old one. The file is
    not fsync'ed: every file written so is an export of the folder's store or a table built from it,
    which ``ego-sim report`` writes again, and the store itself is synced at every commit (an fsync
    per file cost 3-4 ms of wall time each on ext4, 14 files at the end of a campaign).
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("w", newline="", encoding="utf-8") as f:
            yield f
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def text_row(row: Mapping[str, object]) -> TextRow:
    """A row as episodes.csv has it: every value a string, None empty."""
    return {key: "" if value is None else str(value) for key, value in row.items()}


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_file(path) as f:
        f.write(text)


def brief(value: object) -> str:
    """``repr`` (control characters escaped), cut to a length that fits in one line."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def check_row(row: Mapping[str, str], where: str) -> None:
    """Refuse a row whose identity the report cannot build on (the band names a file)."""
    if not row.get("episode_id"):
        raise UserError("has no episode_id", where=where)
    for key, allowed in (("status", STATUSES), ("kind", KINDS)):
        if row.get(key) not in allowed:
            raise UserError(f"{key} {brief(row.get(key))} is not one of {', '.join(allowed)}", where=where)
    if not BAND_NAME.fullmatch(row.get("band") or ""):
        raise UserError(f"band {brief(row.get('band'))} is not a band name (letters, digits, '_')", where=where)
    for key in numeric_columns():
        text = row.get(key) or ""
        if text and not _is_number(text):
            raise UserError(f"{key} {brief(text)} is not a number (of magnitude below {MAX_MAGNITUDE:g})", where=where)
    for key in count_columns():
        text = row.get(key) or ""
        if text and not (_is_number(text) and float(text) >= 0 and float(text).is_integer()):
            raise UserError(f"{key} {brief(text)} is not a count (a whole number >= 0)", where=where)
    for part, whole in COUNTED_AMONG.items():
        if float(row.get(part) or 0) > float(row.get(whole) or 0):
            raise UserError(f"{part} {row.get(part)} is more than {whole} {row.get(whole) or 0}", where=where)
    if row["kind"] == "density" and not 0 < float(row.get("density_veh_per_km_per_lane") or 0) < MAX_MAGNITUDE:
        value = brief(row.get("density_veh_per_km_per_lane"))
        raise UserError(f"density_veh_per_km_per_lane {value} is not a density > 0", where=where)


# Counts, seconds, metres, shares: no episode gives a magnitude near this. Beyond it a value
# comes from a crafted file, and the report's sums and scales of it overflow.
MAX_MAGNITUDE = 1e12


# A count that is a part of another count of the same episode.
COUNTED_AMONG: dict[str, str] = {"decisions_agreeing": "decisions"}


@functools.cache
def numeric_columns() -> tuple[str, ...]:
    """The result fields that hold a number or nothing (from :class:`~ego_sim.result.EpisodeResult`)."""
    numeric = ("float", "int", "float | None", "int | None")
    return tuple(f.name for f in dataclasses.fields(EpisodeResult) if f.type in numeric)


@functools.cache
def count_columns() -> tuple[str, ...]:
    """The result fields that hold a whole number (counts, seeds, a lane index)."""
    return tuple(f.name for f in dataclasses.fields(EpisodeResult) if f.type in ("int", "int | None"))


def _is_number(text: str) -> bool:
    """A number the report can use; nan and inf count as missing, as the report reads them."""
    try:
        number = float(text)
    except ValueError:
        return False
    return not math.isfinite(number) or abs(number) < MAX_MAGNITUDE


def read_episodes_csv(path: Path) -> list[TextRow]:
    """The rows of an ``episodes.csv``, strictly: every row complete, checked and there once.

    Raises:
        UserError: the file is empty, binary, not an episodes.csv, or a line is cut short, has
            the wrong number of fields, a value the report cannot use, or an episode seen before.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UserError(f"cannot read it: {exc.strerror}", where=path) from None
    if not data.strip():
        raise UserError("is empty", where=path)
    if b"\0" in data:
        raise UserError(f"is binary, not a CSV (a NUL byte at offset {data.index(0)})", where=path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"is not UTF-8 text (byte {exc.start})", where=path) from None
    if not text.endswith("\n"):
        raise UserError(
            "the last line is cut short (no line end): a row is incomplete",
            where=f"{path}:{text.count(chr(10)) + 1}",
            hint="remove that line, or run the campaign again",
        )
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise UserError(f"is not an episodes.csv (no column {', '.join(missing)})", where=f"{path}:1")
        if len(set(header)) != len(header):
            raise UserError("names a column twice", where=f"{path}:1")
        rows: list[TextRow] = []
        first: dict[str, int] = {}
        for fields in reader:
            where = f"{path}:{reader.line_num}"
            if len(fields) != len(header):
                raise UserError(f"has {len(fields)} fields where the header has {len(header)}", where=where)
            row = dict(zip(header, fields, strict=True))
            check_row(row, where)
            episode = row["episode_id"]
            if episode in first:
                raise UserError(
                    f"episode {brief(episode)} is there twice (first on line {first[episode]})", where=where
                )
            first[episode] = reader.line_num
            rows.append(row)
    except csv.Error as exc:
        raise UserError(f"is not a readable CSV ({exc})", where=f"{path}:{reader.line_num}") from None
    if not rows:
        raise UserError("holds no episodes (a header only)", where=path)
    return rows
