"""``episodes.csv``: one row per finished episode, on disk the moment the episode finishes.

While a campaign runs, rows are appended in completion order, each one flushed and
fsync'ed, so a Ctrl-C, a dead worker or a killed campaign loses only the episodes in
flight. When the campaign finishes the file is rewritten in canonical order (the order
of the spec's expansion), so the same spec gives the same file whatever the number of
workers or the executor (apart from the wall-clock columns).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO

from ego_sim.campaign.worker import Row
from ego_sim.errors import UserError

EPISODES_CSV = "episodes.csv"


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of an ``episodes.csv``; a last line cut short by a kill is dropped."""
    if not path.exists():
        return []
    text = path.read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    lines = text.splitlines(keepends=True)
    return list(csv.DictReader(lines))


def _write_all(path: Path, header: Sequence[str], rows: Iterable[Mapping[str, object]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(header), restval="", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class EpisodeLog:
    """Appends rows to ``episodes.csv`` durably and knows which episodes it already holds.

    Args:
        path: the CSV file.
        header: the columns (``ego_sim.campaign.worker.columns()``).
        resume: keep the rows already in the file; otherwise the file must not hold any.
        overwrite: start the file afresh even if it holds rows.
    """

    def __init__(self, path: Path, header: Sequence[str], *, resume: bool, overwrite: bool = False):
        self.path = path
        self.header = list(header)
        self.rows: list[dict[str, str]] = []
        existing = read_rows(path) if path.exists() else []
        if existing and not resume and not overwrite:
            raise UserError(
                f"already holds {len(existing)} episodes",
                where=path,
                hint="pass --resume to finish that campaign, --overwrite to start it again, or another --out",
            )
        if resume:
            self.rows = existing
        path.parent.mkdir(parents=True, exist_ok=True)
        old_header = _header_of(path) if resume and path.exists() else None
        if old_header != self.header:
            # A fresh file, or one written by a version with other columns: rewrite it with ours.
            _write_all(path, self.header, self.rows)
        self._file: IO[str] | None = path.open("a", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._file, fieldnames=self.header, restval="", extrasaction="ignore")

    def ids(self, *, ok_only: bool = False) -> set[str]:
        return {r.get("episode_id", "") for r in self.rows if not ok_only or r.get("status") == "ok"}

    def drop(self, episode_ids: set[str]) -> None:
        """Forget rows of these episodes (they are about to run again)."""
        if not episode_ids:
            return
        self.rows = [r for r in self.rows if r.get("episode_id") not in episode_ids]
        self.close()
        _write_all(self.path, self.header, self.rows)
        self._file = self.path.open("a", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._file, fieldnames=self.header, restval="", extrasaction="ignore")

    def append(self, row: Row) -> None:
        if self._file is None:
            raise RuntimeError("episode log is closed")
        self._writer.writerow(row)
        self._file.flush()
        os.fsync(self._file.fileno())
        self.rows.append({k: "" if row.get(k) is None else str(row.get(k)) for k in self.header})

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def finish(self, order: Sequence[str]) -> None:
        """Rewrite the file sorted in canonical ``order`` of episode ids (unknown ids last, by id)."""
        self.close()
        rank = {episode: i for i, episode in enumerate(order)}
        rows = sorted(self.rows, key=lambda r: (rank.get(r.get("episode_id", ""), len(rank)), r.get("episode_id", "")))
        _write_all(self.path, self.header, rows)
        self.rows = rows


def _header_of(path: Path) -> list[str] | None:
    with path.open(newline="", encoding="utf-8") as f:
        first = next(csv.reader(f), None)
    return first
