"""What a rules file's fluents and actions mean on the road: the vocabulary.

A rules file stays pure MDP-ProbLog; the meaning of its words in the
simulator is data, declared in a TOML file beside it (``X.toml`` for
``X.pl``)::

    [fluents.free_NE]          # one table per state fluent of the rules file
    lane = "ego"               # ego | left | right | left2 | right2 (relative to the ego's lane)
    from_m = 0.0               # the region along the road, from the ego's centre [m]; negative = behind
    to_m = 30.0
    holds = "free"             # free | occupied | slower (+ by_mps) | closing (+ ttc_s)

    [fluents.right_lane]
    holds = "in_lane"          # true while the ego is in lane lane_index (0 = the rightmost lane)
    lane_index = 0

    [actions]                  # every action of the rules file maps to one manoeuvre
    cruise = "steady_motion"

A car is *in* a region when its centre is: laterally within the region's lane
(lanes are laid out around the ego's lane centre, the ego's own lane being
``|y| < w/2``, the lane on the left ``w/2 <= y < 3w/2``, the next one
``3w/2 <= y < 5w/2``; the right mirrors it, ``w`` the lane width) and
longitudinally in ``from_m <= x <= to_m``. With the paper's extents (N 0..30 m
ahead, W within 6 m, NW 6..30 m, SW 20..6 m behind) these are exactly the
regions of :mod:`ego_sim.regions` (Fig. 2 of the paper): the 6 m of W are one
car length plus a margin, so a car whose centre is there overlaps the ego or
nearly so.

A region in a lane that does not exist where the ego is (``left`` from the
leftmost lane) never holds a car: ``free`` is true there and the other kinds
are false, whatever a sensor may report beyond the road's edge.

Without a TOML file the built-in paper vocabulary (:data:`PAPER`, written out
as ``rules/driving.toml``) applies. Every mistake is a
:class:`~ego_sim.errors.UserError` naming ``file:line``.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError

LANES: dict[str, int] = {"right2": -2, "right": -1, "ego": 0, "left": 1, "left2": 2}
"""Lane names and their offset from the ego's lane (left positive)."""

REGION_KINDS = ("free", "occupied", "slower", "closing")
LANE_KIND = "in_lane"

STEADY = "steady_motion"
KEEP = "keep_distance"
OVERTAKE = "overtaking"
CHANGE_LEFT = "change_left"
CHANGE_RIGHT = "change_right"
CHANGE_LANE = "change_lane"
MANOEUVRES = (STEADY, KEEP, OVERTAKE, CHANGE_LEFT, CHANGE_RIGHT, CHANGE_LANE)
"""steady_motion: cruise in the lane; keep_distance: follow the car ahead at a safe gap;
overtaking: change left, pass, come back; change_left / change_right: one lane to that side;
change_lane: to the other lane of a two-lane road."""

CAR_LENGTH_M = 4.5
"""Length of the ego and of SUMO's "car" type (sumo_net/vtypes.add.xml) [m]: a car
reaches the ego when their centres are one length apart (bumper to bumper)."""


@dataclass(frozen=True, slots=True)
class RegionFluent:
    """A fluent about a region of a lane around the ego.

    Attributes:
        name: the fluent's name in the rules file.
        lane: ``ego``, ``left``, ``right``, ``left2`` or ``right2``.
        from_m, to_m: the region along the road from the ego's centre [m] (negative = behind).
        holds: ``free``, ``occupied``, ``slower`` or ``closing``.
        by_mps: for ``slower``: by how much a car must be slower than the ego [m/s].
        ttc_s: for ``closing``: the time within which a car would reach the ego [s].
    """

    name: str
    lane: str
    from_m: float
    to_m: float
    holds: str
    by_mps: float | None = None
    ttc_s: float | None = None

    def __post_init__(self) -> None:
        # Files are checked, with a line for the user, when they are read (parse); this guards code.
        if self.lane not in LANES or self.holds not in REGION_KINDS or not self.from_m < self.to_m:
            raise ValueError(f"bad region fluent {self}")
        if (self.holds == "slower") != (self.by_mps is not None) or (self.holds == "closing") != (
            self.ttc_s is not None
        ):
            raise ValueError(f"{self.name}: by_mps goes with slower and ttc_s with closing")

    @property
    def lane_offset(self) -> int:
        """Lanes to the left of the ego's (negative: to the right)."""
        return LANES[self.lane]


@dataclass(frozen=True, slots=True)
class LaneFluent:
    """A fluent true while the ego is in lane ``lane_index`` (0 = the rightmost)."""

    name: str
    lane_index: int


Fluent = RegionFluent | LaneFluent


@dataclass(frozen=True, slots=True)
class Vocabulary:
    """The meaning of a rules file's words.

    Attributes:
        fluents: one per state fluent, in the order the file gives them.
        actions: (action, manoeuvre) pairs, in the order the file gives them.
        source: the TOML file, or ``None`` for the built-in paper vocabulary.
    """

    fluents: tuple[Fluent, ...]
    actions: tuple[tuple[str, str], ...]
    source: Path | None = None

    @property
    def name(self) -> str:
        return "the built-in paper vocabulary" if self.source is None else str(self.source)

    def fluent(self, name: str) -> Fluent:
        for f in self.fluents:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def region_fluents(self) -> tuple[RegionFluent, ...]:
        return tuple(f for f in self.fluents if isinstance(f, RegionFluent))

    def manoeuvre(self, action: str) -> str:
        """The manoeuvre an action of the rules file maps to."""
        return dict(self.actions)[action]

    def action_names(self) -> frozenset[str]:
        return frozenset(a for a, _ in self.actions)


PAPER = Vocabulary(
    fluents=(
        RegionFluent("free_N", "ego", 0.0, 30.0, "free"),
        RegionFluent("free_NW", "left", 6.0, 30.0, "free"),
        RegionFluent("free_SW", "left", -20.0, -6.0, "free"),
        RegionFluent("free_W", "left", -6.0, 6.0, "free"),
    ),
    actions=((KEEP, KEEP), (OVERTAKE, OVERTAKE), (STEADY, STEADY)),
)
"""The paper's four regions (Fig. 2) and three behaviors, as :mod:`ego_sim.regions` lays them out."""


# --- Evaluation: pure functions over arrays ---------------------------------


def lane_offset_of(y_m: npt.ArrayLike, lane_width_m: float) -> npt.NDArray[np.int64]:
    """Lane of each ego-frame lateral position relative to the ego's lane centre (0 = the ego's; left positive).

    The ego's lane is ``|y| < w/2``; lane k > 0 is ``(2k-1) w/2 <= y < (2k+1) w/2``
    and lane -k mirrors it (``-(2k+1) w/2 < y <= -(2k-1) w/2``).
    """
    y = np.asarray(y_m, dtype=np.float64)
    half = lane_width_m / 2
    left = np.floor((y + half) / lane_width_m)
    right = -np.floor((-y + half) / lane_width_m)
    return np.where(y >= 0, left, right).astype(np.int64)


def in_region(
    fluent: RegionFluent, x_m: npt.ArrayLike, y_m: npt.ArrayLike, lane_width_m: float
) -> npt.NDArray[np.bool_]:
    """Which cars (ego-frame centres [m], relative to the ego's lane centre laterally) are in the region."""
    x = np.asarray(x_m, dtype=np.float64)
    lane = lane_offset_of(y_m, lane_width_m)
    return (lane == fluent.lane_offset) & (x >= fluent.from_m) & (x <= fluent.to_m)


def lane_exists(fluent: RegionFluent, ego_lane: int, n_lanes: int) -> bool:
    """Whether the region's lane is on the road when the ego is in lane ``ego_lane``."""
    return 0 <= ego_lane + fluent.lane_offset < n_lanes


def region_hits(
    fluent: RegionFluent,
    x_m: npt.ArrayLike,
    y_m: npt.ArrayLike,
    vx_mps: npt.ArrayLike,
    *,
    ego_lane: int,
    n_lanes: int,
    lane_width_m: float,
) -> npt.NDArray[np.bool_]:
    """Which cars count for a region fluent: in the region (on a lane that exists) and, for ``slower``
    and ``closing``, at such a speed. Arguments as :func:`region_holds`."""
    x = np.asarray(x_m, dtype=np.float64).reshape(-1)
    vx = np.asarray(vx_mps, dtype=np.float64).reshape(-1)
    inside = in_region(fluent, x, np.asarray(y_m, dtype=np.float64).reshape(-1), lane_width_m)
    if not lane_exists(fluent, ego_lane, n_lanes):
        return np.zeros_like(inside)
    if fluent.by_mps is not None:  # slower
        return inside & (vx <= -fluent.by_mps)
    if fluent.ttc_s is not None:  # closing
        return inside & closing_within(x, vx, fluent.ttc_s)
    return inside


def region_holds(
    fluent: RegionFluent,
    x_m: npt.ArrayLike,
    y_m: npt.ArrayLike,
    vx_mps: npt.ArrayLike,
    *,
    ego_lane: int,
    n_lanes: int,
    lane_width_m: float,
) -> bool:
    """The truth value of a region fluent.

    Args:
        x_m, y_m: the other cars' ego-frame centres [m]; ``y_m`` measured from the
            centre of the ego's lane (not from the ego itself).
        vx_mps: their longitudinal velocity relative to the ego [m/s] (negative: slower).
        ego_lane: the lane the ego is in (0 = rightmost); n_lanes: lanes on the road.
        lane_width_m: lane width [m].
    """
    hits = region_hits(fluent, x_m, y_m, vx_mps, ego_lane=ego_lane, n_lanes=n_lanes, lane_width_m=lane_width_m)
    return holds_given(fluent, bool(hits.any()))


def holds_given(fluent: RegionFluent, any_car: bool) -> bool:
    """The fluent's value when some car counts for it (``any_car``, see :func:`region_hits`) or none does."""
    return not any_car if fluent.holds == "free" else any_car


def closing_within(x_m: npt.ArrayLike, vx_mps: npt.ArrayLike, ttc_s: float) -> npt.NDArray[np.bool_]:
    """Which cars would reach the ego (bumper to bumper) within ``ttc_s`` at the present speeds.

    A car ahead closes when it is slower (``vx < 0``), a car behind when it is
    faster; the gap is the centre distance less one car length (zero if they overlap).
    """
    x = np.asarray(x_m, dtype=np.float64)
    vx = np.asarray(vx_mps, dtype=np.float64)
    closing_mps = np.where(x >= 0, -vx, vx)
    gap_m = np.maximum(np.abs(x) - CAR_LENGTH_M, 0.0)
    return (closing_mps > 0) & (gap_m <= ttc_s * closing_mps)


def evaluate(
    vocabulary: Vocabulary,
    x_m: npt.ArrayLike,
    y_m: npt.ArrayLike,
    vx_mps: npt.ArrayLike,
    *,
    ego_lane: int,
    n_lanes: int,
    lane_width_m: float,
) -> dict[str, bool]:
    """Every fluent of the vocabulary, in its order, from the other cars' tracks (see :func:`region_holds`)."""
    out: dict[str, bool] = {}
    for f in vocabulary.fluents:
        if isinstance(f, LaneFluent):
            out[f.name] = ego_lane == f.lane_index
        else:
            out[f.name] = region_holds(
                f, x_m, y_m, vx_mps, ego_lane=ego_lane, n_lanes=n_lanes, lane_width_m=lane_width_m
            )
    return out


def evaluate_cars(
    vocabulary: Vocabulary,
    cars: Sequence[tuple[float, float, float]],
    *,
    ego_lane: int,
    n_lanes: int,
    lane_width_m: float,
) -> dict[str, bool]:
    """:func:`evaluate` on each car's ``(x_m, y_m, vx_mps)``: the few cars of a decision one by one in Python
    floats, the same IEEE arithmetic as the array functions above and so the same truth values (tested), at
    a tenth of numpy's per-call cost. A car with a value that is not finite goes the array way."""
    if not all(math.isfinite(v) for car in cars for v in car):
        xs, ys, vxs = (np.array([car[i] for car in cars], dtype=np.float64) for i in range(3))
        return evaluate(vocabulary, xs, ys, vxs, ego_lane=ego_lane, n_lanes=n_lanes, lane_width_m=lane_width_m)
    w = lane_width_m
    half = w / 2
    # lane_offset_of, per car
    lanes = [math.floor((y + half) / w) if y >= 0 else -math.floor((-y + half) / w) for _, y, _ in cars]
    out: dict[str, bool] = {}
    for name, lane_index, offset, from_m, to_m, by_mps, ttc_s, free in _compiled(vocabulary):
        if lane_index is not None:
            out[name] = ego_lane == lane_index
            continue
        hit = False
        if 0 <= ego_lane + offset < n_lanes:  # lane_exists
            for (x, _, vx), lane in zip(cars, lanes, strict=True):
                if not (lane == offset and from_m <= x <= to_m):  # in_region
                    continue
                if by_mps is not None:  # slower
                    hit = vx <= -by_mps
                elif ttc_s is not None:  # closing_within
                    closing_mps = -vx if x >= 0 else vx
                    hit = closing_mps > 0 and max(abs(x) - CAR_LENGTH_M, 0.0) <= ttc_s * closing_mps
                else:
                    hit = True
                if hit:
                    break
        out[name] = not hit if free else hit  # holds_given
    return out


_Compiled = tuple[str, int | None, int, float, float, float | None, float | None, bool]
_COMPILED: dict[int, tuple[Vocabulary, tuple[_Compiled, ...]]] = {}


def _compiled(vocabulary: Vocabulary) -> tuple[_Compiled, ...]:
    """The vocabulary's fluents as plain tuples for :func:`evaluate_cars`, which reads them at every decision,
    twice: ``(name, lane_index or None, lane_offset, from_m, to_m, by_mps, ttc_s, holds == "free")``; made
    once per vocabulary (kept beside it, so that its id is not another's)."""
    entry = _COMPILED.get(id(vocabulary))
    if entry is not None and entry[0] is vocabulary:
        return entry[1]
    table = tuple(
        (f.name, f.lane_index, 0, 0.0, 0.0, None, None, False)
        if isinstance(f, LaneFluent)
        else (f.name, None, f.lane_offset, f.from_m, f.to_m, f.by_mps, f.ttc_s, f.holds == "free")
        for f in vocabulary.fluents
    )
    _COMPILED[id(vocabulary)] = (vocabulary, table)
    return table


# --- Reading -----------------------------------------------------------------

_REGION_KEYS = {"lane", "from_m", "to_m", "holds", "by_mps", "ttc_s"}
_LANE_KEYS = {"holds", "lane_index"}


class _Lines:
    """Finds the line of a table or key in a TOML file (tomllib keeps no positions)."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.lines = text.splitlines()

    def _table(self, table: str) -> int | None:
        parts = table.split(".")
        pattern = re.compile(r"^\s*\[\s*" + r"\s*\.\s*".join(rf"\"?{re.escape(p)}\"?" for p in parts) + r"\s*\]")
        for i, line in enumerate(self.lines):
            if pattern.match(line):
                return i
        return None

    def __call__(self, table: str, key: str | None = None) -> str:
        start = self._table(table)
        if start is None:
            return str(self.path)
        if key is not None:
            key_pattern = re.compile(rf"^\s*\"?{re.escape(key)}\"?\s*=")
            for i in range(start + 1, len(self.lines)):
                if re.match(r"^\s*\[", self.lines[i]):
                    break
                if key_pattern.match(self.lines[i]):
                    return f"{self.path}:{i + 1}"
        return f"{self.path}:{start + 1}"


def _number(value: object, where: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise UserError(f"{key} must be a number, got {value!r}", where=where, hint=f"write e.g. {key} = 10.0")
    return float(value)


def _region(name: str, table: Mapping[str, object], at: _Lines) -> RegionFluent:
    where = f"fluents.{name}"
    unknown = sorted(set(table) - _REGION_KEYS)
    if unknown:
        raise UserError(
            f"fluent {name}: unknown key {unknown[0]!r}",
            where=at(where, unknown[0]),
            hint=f"a region fluent has the keys {', '.join(sorted(_REGION_KEYS))}",
        )
    for key in ("lane", "from_m", "to_m"):
        if key not in table:
            raise UserError(f"fluent {name}: missing {key}", where=at(where), hint=f"add {key} = ... to its table")
    lane = table["lane"]
    if lane not in LANES:
        raise UserError(
            f"fluent {name}: unknown lane {lane!r}",
            where=at(where, "lane"),
            hint=f"use one of {', '.join(LANES)}",
        )
    holds = str(table["holds"])
    from_m = _number(table["from_m"], at(where, "from_m"), "from_m")
    to_m = _number(table["to_m"], at(where, "to_m"), "to_m")
    if from_m >= to_m:
        raise UserError(
            f"fluent {name}: from_m = {from_m:g} is not before to_m = {to_m:g}",
            where=at(where, "from_m"),
            hint="the region runs from from_m to to_m along the road; give from_m < to_m",
        )
    by_mps = ttc_s = None
    for key, kind in (("by_mps", "slower"), ("ttc_s", "closing")):
        if holds == kind and key not in table:
            raise UserError(
                f'fluent {name}: holds = "{kind}" needs {key}', where=at(where, "holds"), hint=f"add {key} = ..."
            )
        if holds != kind and key in table:
            raise UserError(
                f'fluent {name}: {key} is only for holds = "{kind}"',
                where=at(where, key),
                hint="remove it or change holds",
            )
    if holds == "slower":
        by_mps = _number(table["by_mps"], at(where, "by_mps"), "by_mps")
        if by_mps < 0:
            raise UserError(
                f"fluent {name}: by_mps must be >= 0, got {by_mps:g}",
                where=at(where, "by_mps"),
                hint="it is how much slower than the ego a car must be [m/s]",
            )
    if holds == "closing":
        ttc_s = _number(table["ttc_s"], at(where, "ttc_s"), "ttc_s")
        if ttc_s <= 0:
            raise UserError(
                f"fluent {name}: ttc_s must be > 0, got {ttc_s:g}",
                where=at(where, "ttc_s"),
                hint="it is the time within which a car would reach the ego [s]",
            )
    return RegionFluent(name, str(lane), from_m, to_m, holds, by_mps, ttc_s)


def _lane(name: str, table: Mapping[str, object], at: _Lines) -> LaneFluent:
    where = f"fluents.{name}"
    unknown = sorted(set(table) - _LANE_KEYS)
    if unknown:
        raise UserError(
            f'fluent {name}: {unknown[0]!r} does not apply to holds = "in_lane"',
            where=at(where, unknown[0]),
            hint="an in_lane fluent has only holds and lane_index",
        )
    index = table.get("lane_index")
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise UserError(
            f"fluent {name}: lane_index must be a lane number >= 0 (0 = the rightmost lane), got {index!r}",
            where=at(where, "lane_index" if "lane_index" in table else None),
            hint="write e.g. lane_index = 0",
        )
    return LaneFluent(name, index)


def parse(text: str, path: Path) -> Vocabulary:
    """Read a vocabulary from TOML ``text`` (``path`` names it in errors)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"not valid TOML: {exc}", where=path, hint="fix the syntax at the line TOML names") from None
    at = _Lines(path, text)
    unknown = sorted(set(data) - {"fluents", "actions"})
    if unknown:
        raise UserError(
            f"unknown table {unknown[0]!r}",
            where=at(unknown[0]),
            hint="a vocabulary has [fluents.NAME] tables and one [actions] table",
        )
    fluents_table = data.get("fluents", {})
    actions_table = data.get("actions", {})
    if not isinstance(fluents_table, dict) or not isinstance(actions_table, dict):
        raise UserError(
            "fluents and actions must be tables", where=path, hint="write [fluents.NAME] and [actions] tables"
        )
    fluents: list[Fluent] = []
    for name, table in fluents_table.items():
        if not isinstance(table, dict):
            raise UserError(
                f"fluent {name}: expected a table",
                where=at("fluents", name),
                hint=f"write it as [fluents.{name}] with its keys",
            )
        holds = table.get("holds")
        if holds is None:
            raise UserError(
                f"fluent {name}: missing holds",
                where=at(f"fluents.{name}"),
                hint=f"add holds = one of {', '.join((*REGION_KINDS, LANE_KIND))}",
            )
        if holds == LANE_KIND:
            fluents.append(_lane(name, table, at))
        elif holds in REGION_KINDS:
            fluents.append(_region(name, table, at))
        else:
            raise UserError(
                f"fluent {name}: unknown holds {holds!r}",
                where=at(f"fluents.{name}", "holds"),
                hint=f"use one of {', '.join((*REGION_KINDS, LANE_KIND))}",
            )
    actions: list[tuple[str, str]] = []
    for action, manoeuvre in actions_table.items():
        if manoeuvre not in MANOEUVRES:
            raise UserError(
                f"action {action}: unknown manoeuvre {manoeuvre!r}",
                where=at("actions", action),
                hint=f"use one of {', '.join(MANOEUVRES)}",
            )
        actions.append((action, str(manoeuvre)))
    return Vocabulary(fluents=tuple(fluents), actions=tuple(actions), source=path)


def load(path: Path) -> Vocabulary:
    """Read the vocabulary file ``path``."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UserError(
            f"cannot read the vocabulary: {exc.strerror}",
            where=path,
            hint="check the path given to --vocabulary (or the X.toml beside the rules file)",
        ) from None
    return parse(text, Path(path))


def path_for(rules: Path, override: Path | None = None) -> Path | None:
    """The vocabulary file of rules file ``rules``: ``override``, else ``X.toml`` beside ``X.pl``, else None."""
    if override is not None:
        return Path(override)
    beside = Path(rules).with_suffix(".toml")
    return beside if beside.is_file() else None


def for_rules(rules: Path, override: Path | None = None) -> Vocabulary:
    """The vocabulary that gives ``rules`` its meaning (the built-in paper one when there is no file)."""
    path = path_for(rules, override)
    return PAPER if path is None else load(path)


# --- Checking against a rules file and a road --------------------------------


def _declaration(rules: Path, kind: str, name: str) -> str:
    """``rules:line`` of ``state_fluent(name)`` / ``action(name)`` in the rules file."""
    pattern = re.compile(rf"\b{kind}\(\s*{re.escape(name)}\s*\)")
    try:
        for i, line in enumerate(Path(rules).read_text().splitlines()):
            if pattern.search(line.split("%", 1)[0]):
                return f"{rules}:{i + 1}"
    except OSError:
        pass
    return str(rules)


def _entry(vocabulary: Vocabulary, table: str, key: str | None) -> str:
    if vocabulary.source is None:
        return vocabulary.name
    try:
        text = vocabulary.source.read_text()
    except OSError:
        return str(vocabulary.source)
    return _Lines(vocabulary.source, text)(table, key)


def check_rules(vocabulary: Vocabulary, rules: Path, fluents: Sequence[str], actions: Sequence[str]) -> None:
    """Refuse a vocabulary that does not define exactly the rules file's state fluents and actions."""
    defined = {f.name for f in vocabulary.fluents}
    for name in fluents:
        if name not in defined:
            raise UserError(
                f"state fluent {name} has no meaning in {vocabulary.name}",
                where=_declaration(rules, "state_fluent", name),
                hint=f"add a [fluents.{name}] table to {_suggested(vocabulary, rules)}",
            )
    for name in defined - set(fluents):
        raise UserError(
            f"the vocabulary defines fluent {name}, which {rules} does not declare",
            where=_entry(vocabulary, f"fluents.{name}", None),
            hint=f"a typo? the rules file's state fluents are {', '.join(fluents)}",
        )
    mapped = vocabulary.action_names()
    for name in actions:
        if name not in mapped:
            raise UserError(
                f"action {name} has no manoeuvre in {vocabulary.name}",
                where=_declaration(rules, "action", name),
                hint=f"map it in the [actions] table of {_suggested(vocabulary, rules)}, e.g. {name} = "
                f'"{STEADY}" (manoeuvres: {", ".join(MANOEUVRES)})',
            )
    for name in sorted(mapped - set(actions)):
        raise UserError(
            f"the vocabulary maps action {name}, which {rules} does not declare",
            where=_entry(vocabulary, "actions", name),
            hint=f"a typo? the rules file's actions are {', '.join(actions)}",
        )


def _suggested(vocabulary: Vocabulary, rules: Path) -> str:
    return str(vocabulary.source) if vocabulary.source is not None else str(Path(rules).with_suffix(".toml"))


def check_road(vocabulary: Vocabulary, n_lanes: int) -> None:
    """Refuse manoeuvres and lane fluents that are impossible on a road of ``n_lanes`` lanes."""
    for action, manoeuvre in vocabulary.actions:
        if manoeuvre == CHANGE_LANE and n_lanes != 2:
            raise UserError(
                f"action {action}: change_lane (to the other lane) needs a two-lane road, this one has {n_lanes}",
                where=_entry(vocabulary, "actions", action),
                hint="map it to change_left or change_right, or drive it on the two-lane road (--lanes 2)",
            )
        if manoeuvre in (OVERTAKE, CHANGE_LEFT, CHANGE_RIGHT) and n_lanes < 2:
            raise UserError(
                f"action {action}: {manoeuvre} needs a second lane",
                where=_entry(vocabulary, "actions", action),
                hint="use --lanes 2 or 3",
            )
    for f in vocabulary.fluents:
        if isinstance(f, LaneFluent) and f.lane_index >= n_lanes:
            raise UserError(
                f"fluent {f.name}: lane_index {f.lane_index} does not exist on a {n_lanes}-lane road",
                where=_entry(vocabulary, f"fluents.{f.name}", "lane_index"),
                hint=f"lanes are numbered 0 (rightmost) to {n_lanes - 1}",
            )


def to_toml(vocabulary: Vocabulary) -> str:
    """The vocabulary in its TOML format (round-trips through :func:`parse`)."""
    out: list[str] = []
    for f in vocabulary.fluents:
        out.append(f"[fluents.{f.name}]")
        if isinstance(f, LaneFluent):
            out += [f'holds = "{LANE_KIND}"', f"lane_index = {f.lane_index}"]
        else:
            out += [f'lane = "{f.lane}"', f"from_m = {f.from_m!r}", f"to_m = {f.to_m!r}", f'holds = "{f.holds}"']
            if f.by_mps is not None:
                out.append(f"by_mps = {f.by_mps!r}")
            if f.ttc_s is not None:
                out.append(f"ttc_s = {f.ttc_s!r}")
        out.append("")
    out.append("[actions]")
    out += [f'{a} = "{m}"' for a, m in vocabulary.actions]
    return "\n".join(out) + "\n"
