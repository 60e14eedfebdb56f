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
with a strict reader (one line naming the bad line; a duplicate or a cut row is never counted),
and a campaign does not resume into one (nothing there says what produced it).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import fcntl
import functools
import hashlib
import io
import json
import math
import os
import re
import sqlite3
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, get_args

from ego_sim.campaign.worker import Row, columns
from ego_sim.errors import UserError
from ego_sim.result import EpisodeResult
from ego_sim.spec import ScenarioKind

STORE_FILE = "campaign.sqlite"
LOCK_FILE = "campaign.lock"
EPISODES_CSV = "episodes.csv"
SPEC_TOML = "spec.toml"
CAMPAIGN_JSON = "campaign.json"
POLICY_JSON = "policy.json"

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

# What a file must have to be read as an episodes.csv, and the values the report builds on
# (the band names files: confusion_<band>.csv).
REQUIRED_COLUMNS: tuple[str, ...] = ("episode_id", "status", "kind", "band", "seed", "end_reason")
STATUSES: tuple[str, ...] = ("ok", "failed")
KINDS: tuple[str, ...] = get_args(ScenarioKind)
BAND_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
"""A band's name, as campaign specs allow it (``ego_sim.campaign.spec``); the report names files with it."""

TextRow = dict[str, str]


# ----------------------------------------------------------------------------- files


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[IO[str]]:
    """Write ``path`` through a temporary file beside it, renamed over it once complete.

    A reader sees the old file or the new one, never a part; a kill leaves the old one.
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("w", newline="", encoding="utf-8") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_file(path) as f:
        f.write(text)


def _brief(value: object) -> str:
    """``repr`` (control characters escaped), cut to a length that fits in one line."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# ----------------------------------------------------------------------------- fingerprint


@dataclass(frozen=True, slots=True)
class Fingerprint:
    """What determines a folder's episodes; equal fingerprints give equal rows.

    Attributes:
        spec: the spec's episode-determining fields, nested tables flattened to dotted keys
            (JSON values).
        rules_sha256: content hash of the rules file(s).
        road_sha256: content hash of the road (the files in ``sumo_net/``).
    """

    spec: dict[str, Any]
    rules_sha256: str
    road_sha256: str

    @property
    def spec_sha256(self) -> str:
        return hashlib.sha256(json.dumps(self.spec, sort_keys=True).encode()).hexdigest()

    def to_json(self) -> str:
        return json.dumps(
            {"spec": self.spec, "rules_sha256": self.rules_sha256, "road_sha256": self.road_sha256}, sort_keys=True
        )

    @classmethod
    def from_json(cls, text: str) -> Fingerprint:
        data = json.loads(text)
        return cls(
            spec=dict(data["spec"]), rules_sha256=str(data["rules_sha256"]), road_sha256=str(data["road_sha256"])
        )

    def differences(self, stored: Fingerprint) -> list[str]:
        """What differs from ``stored`` (the folder's), in words: ``duration_s 3.0 there, 6.0 now``."""
        out = []
        for key in sorted(set(self.spec) | set(stored.spec)):
            old, new = stored.spec.get(key, "(absent)"), self.spec.get(key, "(absent)")
            if old != new:
                out.append(f"{key} {_brief(old)} there, {_brief(new)} now")
        if self.rules_sha256 != stored.rules_sha256:
            out.append("the rules file's content")
        if self.road_sha256 != stored.road_sha256:
            out.append("the road (its net, vehicle types or sources)")
        return out


def fingerprint(record: Mapping[str, Any], rules: Iterable[Path], nets: Iterable[Path]) -> Fingerprint:
    """The fingerprint of episodes made from ``record`` (episode-determining fields), the rules
    files ``rules`` and the SUMO nets ``nets``."""
    plain = json.loads(json.dumps(record, default=str))  # tuples, Paths and the like as JSON has them
    return Fingerprint(
        spec=_flatten(plain),
        rules_sha256=files_sha256(sorted(set(rules))),
        road_sha256=files_sha256(road_files(sorted(set(nets)))),
    )


def _flatten(record: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in record.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def road_files(nets: Iterable[Path]) -> tuple[Path, ...]:
    """Every file the roads of ``nets`` are read from: each net, the vehicle types beside it, and the
    plain-XML sources a stale net is rebuilt from (where there are any)."""
    from ego_sim.traffic.net import EDGE_FILE, NODE_FILE, VTYPE_FILE

    return tuple(
        f for net in nets for f in (net.parent / NODE_FILE, net.parent / EDGE_FILE, net, net.parent / VTYPE_FILE)
    )


def files_sha256(files: Iterable[Path]) -> str:
    """One hash over the names and contents of ``files`` (a missing file hashes as missing)."""
    digest = hashlib.sha256()
    for path in files:
        try:
            data = path.read_bytes()
        except OSError:
            data = b"(missing)"
        digest.update(f"{path.name}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()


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


def _text_row(row: Row) -> TextRow:
    """A row as the CSV has it: every value a string, None empty."""
    return {key: "" if value is None else str(value) for key, value in row.items()}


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
        text = _text_row(row)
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


def check_row(row: Mapping[str, str], where: str) -> None:
    """Refuse a row whose identity the report cannot build on (the band names a file)."""
    if not row.get("episode_id"):
        raise UserError("has no episode_id", where=where)
    for key, allowed in (("status", STATUSES), ("kind", KINDS)):
        if row.get(key) not in allowed:
            raise UserError(f"{key} {_brief(row.get(key))} is not one of {', '.join(allowed)}", where=where)
    if not BAND_NAME.fullmatch(row.get("band") or ""):
        raise UserError(f"band {_brief(row.get('band'))} is not a band name (letters, digits, '_')", where=where)
    for key in numeric_columns():
        text = row.get(key) or ""
        if text and not _is_number(text):
            raise UserError(f"{key} {_brief(text)} is not a number (of magnitude below {MAX_MAGNITUDE:g})", where=where)
    for key in count_columns():
        text = row.get(key) or ""
        if text and not (_is_number(text) and float(text) >= 0 and float(text).is_integer()):
            raise UserError(f"{key} {_brief(text)} is not a count (a whole number >= 0)", where=where)
    for part, whole in COUNTED_AMONG.items():
        if float(row.get(part) or 0) > float(row.get(whole) or 0):
            raise UserError(f"{part} {row.get(part)} is more than {whole} {row.get(whole) or 0}", where=where)
    if row["kind"] == "density" and not 0 < float(row.get("density_veh_per_km_per_lane") or 0) < MAX_MAGNITUDE:
        value = _brief(row.get("density_veh_per_km_per_lane"))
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
                where = f"{db}: episode {_brief(episode_id)}"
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
                    f"episode {_brief(episode)} is there twice (first on line {first[episode]})", where=where
                )
            first[episode] = reader.line_num
            rows.append(row)
    except csv.Error as exc:
        raise UserError(f"is not a readable CSV ({exc})", where=f"{path}:{reader.line_num}") from None
    if not rows:
        raise UserError("holds no episodes (a header only)", where=path)
    return rows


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
