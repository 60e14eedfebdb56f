"""Where the project's data files are: ``rules/``, ``sumo_net/``, ``campaigns/`` and ``reports/``.

Two layouts, one set of names:

* a checkout (an editable install, or ``PYTHONPATH`` pointing at the repository):
  the data folders sit at the repository's top level beside ``ego_sim/``;
* an installed wheel (``pip install .``): setup.py ships the same folders inside
  the package as ``ego_sim/_data/<folder>``, found with :mod:`importlib.resources`.

The names below (``RULES_DIR``, ``DEFAULT_RULES``, ``SUMO_NET_DIR``,
``CAMPAIGNS_DIR``, ``REPORTS_DIR``) are computed on first use, not at import.
An installed package is never written to: a rebuilt road net goes to the
user's cache folder (:func:`net_build_dir`), and campaigns write to
``reports/`` in the current working directory.
"""

from __future__ import annotations

import functools
import importlib.resources
import os
from pathlib import Path

from ego_sim.errors import UserError

REPO_ROOT = Path(__file__).resolve().parent.parent
"""The checkout's top level (meaningful in a checkout only)."""

PACKAGED_DATA = "_data"
"""The folder inside the installed package that holds the data folders (see setup.py)."""

# name -> path below the data root
_DATA_NAMES = {
    "RULES_DIR": "rules",
    "DEFAULT_RULES": "rules/driving.pl",
    "SUMO_NET_DIR": "sumo_net",
    "CAMPAIGNS_DIR": "campaigns",
}


@functools.cache
def data_root() -> Path:
    """The folder holding ``rules/``, ``sumo_net/`` and ``campaigns/``: the package's own, else the checkout's.

    Raises:
        UserError: neither is there (a wheel built without its data), or the
            package runs from a zip archive (SUMO and ProbLog read real files).
    """
    packaged = importlib.resources.files("ego_sim") / PACKAGED_DATA
    if packaged.is_dir():
        if not isinstance(packaged, Path):
            raise UserError(
                f"ego_sim's data is inside an archive ({packaged})", hint="install ego-sim unpacked, with pip"
            )
        return packaged
    if (REPO_ROOT / "rules").is_dir() and (REPO_ROOT / "sumo_net").is_dir():
        return REPO_ROOT
    raise UserError(
        "ego_sim's data folders (rules/, sumo_net/, campaigns/) are missing",
        where=Path(__file__).parent,
        hint="reinstall ego-sim with pip, or run it from a checkout of the repository",
    )


def is_installed() -> bool:
    """True when the data comes from an installed package, False in a checkout."""
    return data_root() != REPO_ROOT


def data_file(relative: str | os.PathLike[str]) -> Path:
    """``relative`` (such as ``rules/driving.pl``) below the data root."""
    return data_root() / relative


def cache_dir() -> Path:
    """ego-sim's per-user cache folder: ``$XDG_CACHE_HOME/ego-sim``, else ``~/.cache/ego-sim``."""
    # The XDG base-directory spec: a relative XDG_CACHE_HOME is invalid and is ignored.
    base = os.environ.get("XDG_CACHE_HOME", "")
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".cache"
    return root / "ego-sim"


def net_build_dir(net_dir: Path) -> Path:
    """Where ``ego-sim net`` writes the network built from the sources in ``net_dir``.

    ``net_dir`` itself, except for an installed package's own ``sumo_net/``, which
    is left as pip installed it: then ``<cache_dir()>/sumo_net``.
    """
    if is_installed() and net_dir.resolve() == (data_root() / "sumo_net").resolve():
        return cache_dir() / "sumo_net"
    return net_dir


def __getattr__(name: str) -> Path:
    if name in _DATA_NAMES:
        return data_root() / _DATA_NAMES[name]
    if name == "REPORTS_DIR":
        # A checkout keeps its reports beside the code; an installed package writes where it is run.
        return Path.cwd() / "reports" if is_installed() else REPO_ROOT / "reports"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
