"""Where a set of results came from: code, simulators, inputs, command, date.

A campaign stores :func:`provenance` in ``campaign.json`` (key ``provenance``), and the
report prints it at the top, so a page shared on its own still says what produced it.
Versions come from the installed packages' metadata: nothing here imports SUMO, MuJoCo
or ProbLog (the package that owns each one stays the only importer).
"""

from __future__ import annotations

import hashlib
import shlex
import subprocess
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from ego_sim import __version__, paths

# The simulators' distributions: (key in the record, distribution name). libsumo is the SUMO the
# traffic bridge runs (its version is SUMO's release); eclipse-sumo, installed beside it at the
# same version, provides netconvert. ego-sim's own version is the running package's
# ``__version__`` (a checkout on PYTHONPATH may differ from the installed copy).
VERSIONS: tuple[tuple[str, str], ...] = (
    ("sumo_version", "libsumo"),
    ("mujoco_version", "mujoco"),
    ("problog_version", "problog"),
)

KEYS: tuple[str, ...] = (
    "ego_sim_version",
    "git_commit",
    "git_dirty",
    "sumo_version",
    "mujoco_version",
    "problog_version",
    "python_version",
    "road_file",
    "road_sha256",
    "rules_file",
    "rules_sha256",
    "command_line",
    "date",
)
"""Every key of the record, in the order the report prints them."""


def provenance(
    *,
    rules: Path | None = None,
    road: Path | None = None,
    argv: Sequence[str] | None = None,
    now: datetime | None = None,
) -> dict[str, str | None]:
    """The provenance record: every key of :data:`KEYS`, None where a fact is unknown.

    Args:
        rules: the rules file the policy was solved from (its SHA-256 is recorded).
        road: the SUMO network the episodes ran on (default: the project's ``road.net.xml``).
        argv: the command line (default: ``sys.argv``, the program shown by its name only).
        now: the date to record (default: now, in UTC, to the second).
    """
    if road is None:
        from ego_sim.traffic.net import net_path

        road = net_path()
    record: dict[str, str | None] = {key: _version(dist) for key, dist in VERSIONS}
    record["ego_sim_version"] = __version__
    commit = _git("rev-parse", "HEAD")
    record["git_commit"] = commit
    status = _git("status", "--porcelain", "--untracked-files=no") if commit is not None else None
    record["git_dirty"] = None if status is None else ("yes" if status else "no")
    record["python_version"] = ".".join(map(str, sys.version_info[:3]))
    record["road_file"] = str(road)
    record["road_sha256"] = sha256(road)
    record["rules_file"] = None if rules is None else str(rules)
    record["rules_sha256"] = None if rules is None else sha256(rules)
    args = list(sys.argv if argv is None else argv)
    if args and argv is None:
        args[0] = Path(args[0]).name
    record["command_line"] = shlex.join(args) if args else None
    record["date"] = (now or datetime.now(UTC)).isoformat(timespec="seconds")
    return {key: record[key] for key in KEYS}


def sha256(path: Path) -> str | None:
    """The file's SHA-256 in hex, None when it cannot be read."""
    digest = hashlib.sha256()
    try:
        with Path(path).open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    except OSError:
        return None
    return digest.hexdigest()


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    """``git ARGS`` in the checkout the package runs from; None outside a checkout or without git."""
    if not (paths.REPO_ROOT / ".git").exists():  # an installed copy: a repository above it is not ours
        return None
    try:
        proc = subprocess.run(
            ["git", *args], cwd=paths.REPO_ROOT, capture_output=True, text=True, timeout=30, check=False
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None
