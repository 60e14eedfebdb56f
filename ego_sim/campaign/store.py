"""The campaign folder's store: ``campaign.sqlite``, the one record of what a campaign ran.

A campaign folder holds::

    campaign.sqlite   the store (SQLite in WAL mode): every finished episode keyed by its id, and
                      what produced them: the spec's episode-determining fields and their hash, the
                      content hashes of the rules file and of the road, the resolved spec, the spec's
                      source and the solved policy
    campaign.lock     locked (flock) by the campaign or report writing the folder; names its pid
    episodes.csv, campaign.json, policy.json, spec.toml         exports of the store

A row is committed the moment its episode finishes, in one transaction, with the episode id as
the primary key: a duplicate cannot be stored, and a kill at any moment leaves the store as it
was after the last finished episode. While a campaign runs, rows are also appended to
``episodes.csv`` for whoever watches it; when the campaign ends or is interrupted, and whenever
``ego-sim report`` runs, the exports are rewritten from the store (a temporary file, then a
rename) in canonical order, so the same spec gives the same file whatever the number of workers
or the executor (apart from the wall-clock columns). A cut line in ``episodes.csv`` is only a
stale view; the store never reads it.

Why SQLite: it is in the standard library, one file, and gives exactly what an append log had
to reinvent and got wrong: atomic commits that survive a kill (and, with ``synchronous=FULL``, a
power cut), a primary key, and readers that see a consistent snapshot while a campaign writes.
One JSON file per episode (written and renamed) would be as safe for rows but not for the
record beside them, and 10^7 files is a poor folder.

Folders written by earlier versions hold only ``episodes.csv``: :func:`read_folder` reads it
with the strict reader of :mod:`ego_sim.campaign.csvfile` (one line naming the bad line; a
duplicate or a cut row is never counted), and a campaign does not resume into one (nothing
there says what produced it). What determines the episodes: :mod:`ego_sim.campaign.fingerprint`.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import json
import os
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from ego_sim.campaign.csvfile import (
    TextRow,
    atomic_file,
    brief,
    check_row,
    read_episodes_csv,
    text_row,
    write_text_atomic,
)
from ego_sim.campaign.fingerprint import Fingerprint
from ego_sim.campaign.worker import Row, columns
from ego_sim.errors import UserError

STORE_FILE = "campaign.sqlite"
LOCK_FILE = "campaign.lock"
EPISODES_CSV = "episodes.csv"
SPEC_TOML = "spec.toml"
CAMPAIGN_JSON = "campaign.json"
POLICY_JSON = "policy.json"
VIDEOS_DIR = "videos"
"""A campaign folder's videos: ``videos/<episode_id>.mp4``, shown beside the episode's row in the report."""

# The exports and the meta key each is written from.
EXPORTS: tuple[tuple[str, str], ...] = ((SPEC_TOML, "spec_toml"), (CAMPAIGN_JSON, "campaign"), (POLICY_JSON, "policy"))

SCHEMA_VERSION = 1
# Rows are JSON objects of about 1.3 kB: ordinary rowid tables keep them 2.5 times smaller than
# WITHOUT ROWID ones (SQLite advises those for rows under a twentieth of a page), measured on
# paper_quick's 64 episodes (120 kB against 315 kB).
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS episodes (
    episode_id TEXT PRIMARY KEY,
    position INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    row TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS episodes_in_order ON episodes (position, episode_id);
"""


# ----------------------------------------------------------------------------- the lock


class FolderLock:
    """An exclusive ``flock`` on ``folder/campaign.lock`` while a process writes the folder.

    The holder writes its pid and role into the file, so whoever is refused can be told who
    holds it. The kernel releases the lock when the holder ends, however it ends (SIGKILL too).

    Args:
        folder: the campaign folder (it must exist).
        holder: what the holder is, e.g. ``ego-sim campaign``.
        create: create the lock file if missing; otherwise a folder without one is not locked
            (no campaign of this version ever ran there).
    """

    def __init__(self, folder: Path, holder: str, *, create: bool = True):
        self._file: IO[str] | None = None
        path = folder / LOCK_FILE
        try:
            fd = os.open(path, os.O_RDWR | (os.O_CREAT if create else 0), 0o644)
        except FileNotFoundError:
            if create:
                raise UserError("folder not found", where=folder) from None
            return
        except OSError as exc:
            raise UserError(f"cannot open its lock file: {exc.strerror}", where=path) from None
        f = os.fdopen(fd, "r+", encoding="utf-8", errors="replace")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = "".join(c for c in f.read(200).strip() if c.isprintable()) or "another process"
            f.close()
            raise UserError(
                f"in use by {other}", where=folder, hint="wait for it to end, or use another folder"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} ({holder})\n")
        f.flush()
        self._file = f

    def release(self) -> None:
        if self._file is not None:
            self._file.close()  # closing the last descriptor releases the flock
            self._file = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.release()


# ----------------------------------------------------------------------------- the database


def _connect(db: Path) -> sqlite3.Connection:
    """Open an existing store; refuse a file that is not one (or is of a newer version)."""
    conn = sqlite3.connect(db, isolation_level=None)
    try:
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.DatabaseError as exc:
        conn.close()
        raise UserError(
            f"is not a campaign store ({exc})", where=db, hint="remove it, or run the campaign again with --overwrite"
        ) from None
    if version > SCHEMA_VERSION:
        conn.close()
        raise UserError(f"was written by a newer ego-sim (store version {version})", where=db)
    if version != SCHEMA_VERSION or not {"meta", "episodes"} <= tables:
        conn.close()
        raise UserError(
            "is not a campaign store (no ego-sim tables)",
            where=db,
            hint="remove it, or run the campaign again with --overwrite",
        )
    return conn


def _create(db: Path) -> sqlite3.Connection:
    """A new, empty store, built beside ``db`` and renamed into place: no one sees half a store."""
    tmp = db.with_name(db.name + ".tmp")
    for suffix in ("", "-wal", "-shm"):
        Path(f"{tmp}{suffix}").unlink(missing_ok=True)
    conn = sqlite3.connect(tmp, isolation_level=None)
    try:
        conn.execute("PRAGMA journal_mode = WAL")  # kept in the file
        conn.executescript(_SCHEMA + f"PRAGMA user_version = {SCHEMA_VERSION};")
    finally:
        conn.close()  # the last connection: the log is folded into the file and removed
    os.replace(tmp, db)
    return _connect(db)


@contextlib.contextmanager
def _transaction(conn: sqlite3.Connection) -> Iterator[None]:
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")


def _meta(conn: sqlite3.Connection) -> dict[str, str]:
    return dict(conn.execute("SELECT key, value FROM meta").fetchall())


def _stored_rows(conn: sqlite3.Connection) -> Iterator[tuple[str, str]]:
    """``(episode_id, row JSON)`` in canonical order."""
    yield from conn.execute("SELECT episode_id, row FROM episodes ORDER BY position, episode_id")


def _export(folder: Path, conn: sqlite3.Connection) -> None:
    """Rewrite the folder's exports from the store, each atomically."""
    meta = _meta(conn)
    for name, key in EXPORTS:
        if key in meta:
            write_text_atomic(folder / name, meta[key])
        else:  # a file left by the campaign this folder held before --overwrite
            (folder / name).unlink(missing_ok=True)
    header = json.loads(meta["columns"]) if "columns" in meta else columns()
    with atomic_file(folder / EPISODES_CSV) as f:
        writer = csv.DictWriter(f, fieldnames=header, restval="", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(json.loads(text) for _, text in _stored_rows(conn))


class CampaignStore:
    """A campaign folder's store, open for one run: the folder stays locked until :meth:`close`.

    :meth:`open` locks and checks; :meth:`start` is the first write; :meth:`add` stores a
    finished episode; :meth:`finish` rewrites the exports; :meth:`close` (also on leaving a
    ``with`` block, interrupted or not) finishes and unlocks.
    """

    def __init__(self, folder: Path, lock: FolderLock, fp: Fingerprint):
        self.folder = folder
        self.fingerprint = fp
        self.db = folder / STORE_FILE
        self._lock = lock
        self._conn: sqlite3.Connection | None = None
        self._reset = True  # no episodes worth keeping: the store starts afresh
        self._unlink = False  # the file there is not a store (only with --overwrite)
        self._live: IO[str] | None = None
        self._writer: csv.DictWriter[str] | None = None

    @classmethod
    def open(cls, folder: Path, fp: Fingerprint, *, resume: bool, overwrite: bool) -> CampaignStore:
        """Lock ``folder`` and check that this run may write it; nothing is written but the lock file.

        Raises:
            UserError: the folder is a file, is locked by another process, holds episodes
                (without ``resume`` or ``overwrite``), holds another spec's episodes (with
                ``resume``: the line lists what differs), or was written by an earlier version.
        """
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise UserError("is a file, not a folder", where=folder, hint="pass a new or a campaign's folder as --out")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create the folder: {exc.strerror}", where=folder) from None
        store = cls(folder, FolderLock(folder, "ego-sim campaign"), fp)
        try:
            store._check(fp, resume=resume, overwrite=overwrite)
        except BaseException:
            store.close(export=False)
            raise
        return store

    def _check(self, fp: Fingerprint, *, resume: bool, overwrite: bool) -> None:
        if self.db.exists():
            try:
                conn = _connect(self.db)
            except UserError:
                if not overwrite:
                    raise
                self._unlink = True
                return
            self._conn = conn
            count = conn.execute("SELECT count(*) FROM episodes").fetchone()[0]
            if overwrite or count == 0:
                return
            if not resume:
                raise UserError(
                    f"already holds {count} episodes",
                    where=self.folder,
                    hint="pass --resume to finish that campaign, --overwrite to start it again, or another --out",
                )
            stored = _meta(conn).get("fingerprint")
            differs = fp.differences(Fingerprint.from_json(stored)) if stored else ["(no record of its spec)"]
            if differs:
                raise UserError(
                    f"holds {count} episodes of another campaign; differs: {'; '.join(differs)}",
                    where=self.folder,
                    hint="resume with the spec, rules and road that wrote it, or use --overwrite or another --out",
                )
            self._reset = False
        elif (self.folder / EPISODES_CSV).exists() and not overwrite:
            if resume:
                raise UserError(
                    "its episodes.csv was written by an earlier ego-sim (no campaign.sqlite): nothing records "
                    "what produced it, so a campaign cannot resume into it",
                    where=self.folder,
                    hint="'ego-sim report' still reads it; start afresh with --overwrite, or use another --out",
                )
            raise UserError(
                "already holds an episodes.csv (of an earlier ego-sim)",
                where=self.folder,
                hint="pass --overwrite to start afresh, or another --out",
            )

    def stored_policy(self) -> str | None:
        """The policy (``policy.json`` text) stored with the episodes being resumed, if any."""
        if self._reset or self._conn is None:
            return None
        return _meta(self._conn).get("policy")

    def start(
        self,
        *,
        campaign: str | None = None,
        spec_toml: str | None = None,
        policy: str | None = None,
        retry_failed: bool = False,
    ) -> None:
        """The first write: the campaign's record (the store created or emptied first), the failed
        episodes dropped with ``retry_failed``, and the exports; then ``episodes.csv`` is opened for
        the rows to come.

        Args:
            campaign, spec_toml, policy: the texts of ``campaign.json``, ``spec.toml``, ``policy.json``.
        """
        if self._unlink:
            for suffix in ("", "-wal", "-shm"):
                Path(f"{self.db}{suffix}").unlink(missing_ok=True)
        if self._conn is None:
            self._conn = _create(self.db)
        conn = self._conn
        conn.execute("PRAGMA synchronous = FULL")
        values = {
            "fingerprint": self.fingerprint.to_json(),
            "spec_sha256": self.fingerprint.spec_sha256,
            "columns": json.dumps(columns()),
            "campaign": campaign,
            "spec_toml": spec_toml,
            "policy": policy,
        }
        with _transaction(conn):
            if self._reset:
                conn.execute("DELETE FROM episodes")
                conn.execute("DELETE FROM meta")
            if retry_failed:
                conn.execute("DELETE FROM episodes WHERE status != 'ok'")
            conn.executemany(
                "INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                [(k, v) for k, v in values.items() if v is not None],
            )
        _export(self.folder, conn)
        self._live = (self.folder / EPISODES_CSV).open("a", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._live, fieldnames=columns(), restval="", extrasaction="ignore")

    def ids(self) -> set[str]:
        """Episode ids in the store (once :meth:`start` has run)."""
        if self._conn is None or self._live is None:
            raise RuntimeError("the store is not started")
        return {r[0] for r in self._conn.execute("SELECT episode_id FROM episodes")}

    def add(self, position: int, row: Row) -> None:
        """Store one finished episode (committed before this returns), then show it in ``episodes.csv``.

        Args:
            position: its place in the campaign's canonical order.
            row: the ``episodes.csv`` row; its ``episode_id`` is the key.
        """
        if self._conn is None or self._writer is None or self._live is None:
            raise RuntimeError("the store is not started")
        text = text_row(row)
        with _transaction(self._conn):
            self._conn.execute(
                "INSERT INTO episodes (episode_id, position, status, row) VALUES (?, ?, ?, ?)",
                (text["episode_id"], position, text.get("status", ""), json.dumps(text)),
            )
        self._writer.writerow(text)
        self._live.flush()

    def finish(self, *, export: bool = True) -> None:
        """Rewrite the exports in canonical order (if started) and close the store; the folder stays locked."""
        try:
            if self._live is not None:
                self._live.close()
                self._live = None
                if export and self._conn is not None:
                    _export(self.folder, self._conn)
        finally:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def close(self, *, export: bool = True) -> None:
        """:meth:`finish`, then unlock the folder."""
        try:
            self.finish(export=export)
        finally:
            self._lock.release()

    def __enter__(self) -> CampaignStore:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


# ----------------------------------------------------------------------------- reading a folder


@dataclass(frozen=True, slots=True)
class FolderData:
    """What a campaign folder holds, read and checked.

    Attributes:
        folder: the folder.
        rows: the episodes in canonical order, each value a string.
        campaign: the text of its ``campaign.json`` record, if any.
        policy: the text of its ``policy.json`` record, if any.
        stored: True when it came from ``campaign.sqlite``, False for an earlier version's ``episodes.csv``.
    """

    folder: Path
    rows: list[TextRow]
    campaign: str | None
    policy: str | None
    stored: bool

    def where(self, name: str) -> str:
        """Where the record ``name`` (``policy.json``, ...) was read from, for a message."""
        return f"{self.folder / STORE_FILE} ({name})" if self.stored else str(self.folder / name)


def read_folder(folder: Path) -> FolderData:
    """The folder's episodes and records: from its store, or else from an earlier version's files.

    Raises:
        UserError: no episodes there, or a file that is not what it should be (one line naming it
            and, for ``episodes.csv``, the line).
    """
    db = folder / STORE_FILE
    if db.is_file():
        conn = _connect(db)
        try:
            meta = _meta(conn)
            rows = []
            for episode_id, text in _stored_rows(conn):
                where = f"{db}: episode {brief(episode_id)}"
                try:
                    row = json.loads(text)
                except ValueError:
                    row = None
                if not isinstance(row, dict) or row.get("episode_id") != episode_id:
                    raise UserError("is not a stored row", where=where)
                check_row(row, where)
                rows.append({str(k): str(v) for k, v in row.items()})
        except sqlite3.DatabaseError as exc:
            raise UserError(f"cannot be read ({exc})", where=db) from None
        finally:
            conn.close()
        if not rows:
            raise UserError("holds no finished episode yet", where=db, hint="run or --resume the campaign")
        return FolderData(folder, rows, meta.get("campaign"), meta.get("policy"), stored=True)
    path = folder / EPISODES_CSV
    if not path.is_file():
        raise UserError(
            "no episodes.csv here (and no campaign.sqlite)",
            where=folder,
            hint="pass the folder a campaign wrote (its --out)",
        )
    rows = read_episodes_csv(path)
    return FolderData(folder, rows, _read_text(folder / CAMPAIGN_JSON), _read_text(folder / POLICY_JSON), stored=False)


def _read_text(path: Path) -> str | None:
    if not path.exists():
        return None
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read it: {exc}", where=path) from None


def export_folder(folder: Path) -> None:
    """Rewrite ``episodes.csv``, ``campaign.json``, ``policy.json`` and ``spec.toml`` from the store."""
    conn = _connect(folder / STORE_FILE)
    try:
        _export(folder, conn)
    finally:
        conn.close()


def stored_rows(folder: Path) -> list[TextRow]:
    """The rows in ``folder``'s store right now (none if it has no store), unchecked: for watching a run."""
    db = folder / STORE_FILE
    if not db.is_file():
        return []
    conn = _connect(db)
    try:
        return [json.loads(text) for _, text in _stored_rows(conn)]
    finally:
        conn.close()
