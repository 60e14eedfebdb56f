"""The road: build ``sumo_net/road.net.xml`` from its plain-XML sources and read its geometry.

``road.net.xml`` is committed, so a clean clone runs without building; it is
rebuilt with netconvert (from the eclipse-sumo package) whenever it is missing
or older than one of its sources. In a checkout the rebuilt net replaces the
committed one; an installed package's ``sumo_net/`` is left as it is and the
rebuilt net, with copies of its sources and vehicle types, goes to the user's
cache folder (``ego_sim.paths.net_build_dir``).
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from ego_sim import paths
from ego_sim.errors import UserError
from ego_sim.types import RoadGeometry

NODE_FILE = "road.nod.xml"
EDGE_FILE = "road.edg.xml"
VTYPE_FILE = "vtypes.add.xml"
NET_FILE = "road.net.xml"

# The files netconvert reads; a change to any of them makes road.net.xml stale.
SOURCES = (NODE_FILE, EDGE_FILE)

LANE_COUNTS = (2, 3)
"""The roads: one straight edge ``road`` between the same two nodes, with two or three lanes.
Each has its own edge file and net (``road.*`` for two lanes, ``road_3lanes.*`` for three);
both share the nodes and the vehicle types."""


def edge_file(lanes: int = 2) -> str:
    """The edge source of the road with ``lanes`` lanes."""
    return EDGE_FILE if lanes == 2 else f"road_{lanes}lanes.edg.xml"


def net_file(lanes: int = 2) -> str:
    """The built net of the road with ``lanes`` lanes."""
    return NET_FILE if lanes == 2 else f"road_{lanes}lanes.net.xml"


def sources(lanes: int = 2) -> tuple[str, str]:
    """The files netconvert reads for the road with ``lanes`` lanes."""
    return (NODE_FILE, edge_file(lanes))


def check_lanes(lanes: int, where: str = "--lanes") -> int:
    """``lanes`` if a road with that many lanes exists, else a UserError naming ``where``."""
    if isinstance(lanes, bool) or lanes not in LANE_COUNTS:
        raise UserError(
            f"there is no road with {lanes!r} lanes", where=where, hint=f"use one of {', '.join(map(str, LANE_COUNTS))}"
        )
    return lanes


# git does not keep modification times: a checkout writes every file "now", in no set order, so
# in a fresh clone a source can be a few milliseconds newer than the committed net. A source
# counts as newer only by more than this [s].
MTIME_SLACK_S = 2.0


def _default(net_dir: Path | None) -> Path:
    return paths.SUMO_NET_DIR if net_dir is None else net_dir


def net_path(net_dir: Path | None = None, lanes: int = 2) -> Path:
    """Where the built network is (it may not exist yet; see :func:`ensure_net`); default ``sumo_net/``."""
    return _default(net_dir) / net_file(lanes)


def vtypes_path(net_dir: Path | None = None) -> Path:
    """The additional file with the vehicle types ``car`` and ``ego`` and the route ``road``."""
    return _default(net_dir) / VTYPE_FILE


def sumo_home() -> Path:
    """SUMO's installation directory, from the eclipse-sumo Python package."""
    try:
        import sumo
    except ModuleNotFoundError as exc:
        raise UserError(
            "SUMO is not installed (the Python package 'eclipse-sumo' is missing)",
            hint="install the project with pip install -e '.[test]'",
        ) from exc
    return Path(sumo.SUMO_HOME)


def _netconvert() -> Path:
    exe = sumo_home() / "bin" / "netconvert"
    if not exe.exists():
        raise UserError(f"netconvert not found at {exe}", hint="reinstall the eclipse-sumo package")
    return exe


def _older_than_sources(out: Path, net_dir: Path, lanes: int) -> bool:
    if not out.exists():
        return True
    built = out.stat().st_mtime
    return any(
        (net_dir / src).stat().st_mtime > built + MTIME_SLACK_S for src in sources(lanes) if (net_dir / src).exists()
    )


def is_stale(net_dir: Path | None = None, lanes: int = 2) -> bool:
    """True when the net is missing or older than one of its sources (by more than MTIME_SLACK_S)."""
    net_dir = _default(net_dir)
    return _older_than_sources(net_dir / net_file(lanes), net_dir, lanes)


def ensure_net(force: bool = False, net_dir: Path | None = None, lanes: int = 2) -> Path:
    """The path of a current net of the ``lanes``-lane road for the sources in ``net_dir`` (default ``sumo_net/``).

    That is ``net_dir``'s own net unless it is stale (or ``force``); then one
    rebuilt with netconvert in :func:`ego_sim.paths.net_build_dir` (``net_dir``
    itself, or the user's cache for an installed package), where a net already
    rebuilt and newer than the sources is reused. The new net is written to a
    temporary file and moved into place, so a concurrent reader never sees a
    half-written network.

    Raises:
        UserError: a source is missing or netconvert fails (with netconvert's message).
    """
    net_dir = _default(net_dir)
    check_lanes(lanes)
    if not force and not is_stale(net_dir, lanes):
        return net_dir / net_file(lanes)
    for src in sources(lanes):
        if not (net_dir / src).exists():
            raise UserError("road source file is missing", where=net_dir / src, hint="restore it from git")
    build_dir = paths.net_build_dir(net_dir)
    out = build_dir / net_file(lanes)
    if build_dir != net_dir:
        if not force and not _older_than_sources(out, net_dir, lanes):
            return out
        build_dir.mkdir(parents=True, exist_ok=True)
        # The traffic bridge reads the vehicle types from the net's own folder.
        for name in (*sources(lanes), VTYPE_FILE):
            shutil.copyfile(net_dir / name, build_dir / name)
    fd, tmp_name = tempfile.mkstemp(prefix=".road.", suffix=".net.xml", dir=build_dir)
    os.close(fd)
    tmp = Path(tmp_name)
    cmd = [
        str(_netconvert()),
        "--node-files",
        NODE_FILE,
        "--edge-files",
        edge_file(lanes),
        "--output-file",
        tmp.name,
        # netconvert otherwise shifts the network so that its lower-left corner is at (0, 0);
        # the nodes' coordinates are meant as the world frame.
        "--offset.disable-normalization",
        "true",
        "--no-turnarounds",
        "true",
        "--no-warnings",
        "true",
    ]
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    try:
        proc = subprocess.run(cmd, cwd=build_dir, env=env, capture_output=True, text=True, check=False)
        if proc.returncode != 0 or tmp.stat().st_size == 0:
            message = " ".join((proc.stderr or proc.stdout).split()) or f"exit status {proc.returncode}"
            raise UserError(f"netconvert failed: {message}", where=net_dir, hint="check the plain-XML road sources")
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


ROADS_DIR = "roads"
"""The cache's subfolder of roads built to a length: ``<cache_dir()>/roads/<length>m/``."""


def road_of_length(length_m: float, sources: Path | None = None, lanes: int = 2) -> Path:
    """A net of the ``lanes``-lane road in ``sources`` (default ``sumo_net/``) made ``length_m`` [m] long,
    built once.

    The road's far end node is moved to ``x = start + length_m``; the edge, lanes and vehicle types
    stay those of ``sources``. The net and its sources live in ``<cache_dir()>/roads/<length>m/``
    (a file written whole, then renamed, so concurrent workers never read half of one).

    Raises:
        UserError: the sources cannot be read, or netconvert fails.
    """
    import xml.etree.ElementTree as ET

    sources = _default(sources)
    try:
        tree = ET.parse(sources / NODE_FILE)
    except (OSError, ET.ParseError) as exc:
        raise UserError(f"cannot read the road's nodes: {exc}", where=sources / NODE_FILE) from None
    nodes = sorted(tree.getroot().iter("node"), key=lambda n: float(n.get("x", "0")))
    if len(nodes) != 2:
        raise UserError(f"a road of a chosen length needs two nodes, found {len(nodes)}", where=sources / NODE_FILE)
    nodes[1].set("x", repr(float(nodes[0].get("x", "0")) + float(length_m)))
    folder = paths.cache_dir() / ROADS_DIR / f"{float(length_m):g}m"
    folder.mkdir(parents=True, exist_ok=True)
    texts = {
        NODE_FILE: ET.tostring(tree.getroot(), encoding="unicode"),
        edge_file(lanes): (sources / edge_file(lanes)).read_text(encoding="utf-8"),
        VTYPE_FILE: (sources / VTYPE_FILE).read_text(encoding="utf-8"),
    }
    for name, text in texts.items():
        target = folder / name
        if not target.exists() or target.read_text(encoding="utf-8") != text:
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", dir=folder)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            Path(tmp).replace(target)
    return ensure_net(net_dir=folder, lanes=lanes)


_ROADS: dict[tuple[str, int, int], RoadGeometry] = {}
"""The roads read in this process, by net file (resolved path, modification time [ns], size [bytes])."""


def read_road(net_path: Path) -> RoadGeometry:
    """The road's geometry from a built net: its one edge, lane centre lines, lane width, x extent.
    Read once per process and net file version (a campaign worker's episodes share it).

    Raises:
        UserError: the net is not one straight edge along +x with lanes of equal width.
    """
    if not net_path.exists():
        raise UserError("SUMO network not found", where=net_path, hint="build it with 'ego-sim net'")
    st = net_path.stat()
    key = (str(net_path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _ROADS:
        _ROADS[key] = _read_road(net_path)
    return _ROADS[key]


def _read_road(net_path: Path) -> RoadGeometry:
    import sumolib

    net = sumolib.net.readNet(str(net_path))
    edges = list(net.getEdges(withInternal=False))
    if len(edges) != 1:
        raise UserError(f"expected one edge, found {len(edges)}", where=net_path)
    edge = edges[0]
    lanes = sorted(edge.getLanes(), key=lambda lane: lane.getIndex())
    centres: list[float] = []
    xs: list[float] = []
    for lane in lanes:
        (x0, y0), (x1, y1) = lane.getShape()[0], lane.getShape()[-1]
        if abs(y1 - y0) > 1e-6 or x1 <= x0 or len(lane.getShape()) != 2:
            raise UserError(f"lane {lane.getID()} is not a straight line along +x", where=net_path)
        centres.append(float(y0))
        xs.extend((float(x0), float(x1)))
    width_m = float(lanes[0].getWidth())
    if any(not math.isclose(lane.getWidth(), width_m, abs_tol=1e-6) for lane in lanes):
        raise UserError("lanes have different widths", where=net_path)
    if any(not math.isclose(b - a, width_m, abs_tol=1e-3) for a, b in itertools.pairwise(centres)):
        raise UserError("lane centre lines are not one lane width apart", where=net_path)
    return RoadGeometry(
        edge_id=edge.getID(),
        x_start_m=min(xs),
        x_end_m=max(xs),
        lane_center_y_m=tuple(centres),
        lane_width_m=width_m,
    )
