"""Scenarios from a state: cars placed so that a model's fluents hold at the first decision.

``ego-sim run --state free_NE=F,free_NW=T,... --lane K`` and campaign specs'
``states`` name a truth value for every region fluent of the vocabulary;
``in_lane`` fluents follow from the ego's lane. The placement rule is the
paper scenarios' (:mod:`ego_sim.scenario`): every car is put so that, if both
it and the ego kept their initial speeds, its centre would be at its spot at
the first decision, jittered along the road.

* Each fluent whose value needs a car (``free`` false, ``occupied``,
  ``slower`` or ``closing`` true) gets one in its region, unless a car placed
  for an earlier fluent already makes it true. The spot is the point of the
  region farthest from its ends and from every region of the same lane that
  must stay empty.
* A car's speed is drawn uniform in the band, then moved into the interval
  every fluent whose region holds it demands: slower than the ego by
  ``by_mps`` plus a margin for a ``slower`` fluent that is true, no slower
  than ``by_mps`` less a margin for one that is false; closing (or not)
  with a margin on the time to reach the ego for ``closing`` fluents.
* The placed state is then checked on the cars moved by the jitter and a
  margin along the road, across their lane and in speed: every fluent must
  keep its value, or the state is refused as not placeable robustly.

Regions of a lane that does not exist where the ego is hold no car, so a
state that asks for one there cannot be placed.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ego_sim import vocabulary as voc
from ego_sim import vtypes
from ego_sim.errors import UserError
from ego_sim.scenario import Scenario, ScenarioCar, ego_start
from ego_sim.types import Band, RoadGeometry

POSITION_MARGIN_M = 1.5
"""Beyond the jitter, how far along the road a car may be off its spot and the state still hold [m]."""

LATERAL_MARGIN_M = 0.6
"""How far across its lane a car (or the ego) may be off the centre and the state still hold [m]."""

SPEED_MARGIN_MPS = 1.2
"""How far a perceived relative speed may be off and ``slower``/``closing`` fluents still hold [m/s]."""

MIN_SPACING_M = 8.0
"""Least distance between the centres of two placed cars in one lane [m] (a car length and a gap)."""


def parse_state(text: str, where: str = "--state") -> dict[str, bool]:
    """``free_N=F,free_NW=T`` -> ``{"free_N": False, "free_NW": True}`` (T/F, true/false, 1/0)."""
    out: dict[str, bool] = {}
    values = {"t": True, "true": True, "1": True, "f": False, "false": False, "0": False}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        name, sep, value = (s.strip() for s in part.partition("="))
        if not sep or not name or value.lower() not in values:
            raise UserError(f"{part!r} is not fluent=T or fluent=F", where=where, hint="write e.g. free_N=F,free_W=T")
        if name in out:
            raise UserError(f"fluent {name} is given twice", where=where, hint="give each fluent once")
        out[name] = values[value.lower()]
    return out


def state_text(state: Mapping[str, bool]) -> str:
    """The inverse of :func:`parse_state`."""
    return ",".join(f"{k}={'T' if v else 'F'}" for k, v in state.items())


def _empty_value(f: voc.RegionFluent) -> bool:
    """The fluent's value with no car in its region."""
    return f.holds == "free"


def complete(
    vocabulary: voc.Vocabulary,
    state: Mapping[str, bool],
    *,
    lane: int,
    n_lanes: int,
    order: Sequence[str] | None = None,
    where: str = "--state",
) -> dict[str, bool]:
    """Every fluent's value: the given region fluents and the ``in_lane`` ones that follow from ``lane``.

    Args:
        order: the rules file's fluent order for the result (default: the vocabulary's).

    Raises:
        UserError: an unknown fluent, a region fluent not given, an ``in_lane`` fluent
            contradicting ``lane``, or a car asked for in a lane that does not exist.
    """
    names = [f.name for f in vocabulary.fluents]
    unknown = [k for k in state if k not in names]
    if unknown:
        raise UserError(
            f"{vocabulary.name} has no fluent {unknown[0]}", where=where, hint=f"its fluents are {', '.join(names)}"
        )
    missing = [f.name for f in vocabulary.region_fluents if f.name not in state]
    if missing:
        raise UserError(
            f"the state does not give {', '.join(missing)}",
            where=where,
            hint="give every region fluent of the vocabulary a value (T or F)",
        )
    out: dict[str, bool] = {}
    for f in vocabulary.fluents:
        if isinstance(f, voc.LaneFluent):
            value = lane == f.lane_index
            if f.name in state and state[f.name] != value:
                raise UserError(
                    f"{f.name}={'T' if state[f.name] else 'F'} contradicts --lane {lane}",
                    where=where,
                    hint=f"{f.name} holds exactly in lane {f.lane_index}; leave it out, it follows from the lane",
                )
        else:
            value = state[f.name]
            if not voc.lane_exists(f, lane, n_lanes) and value != _empty_value(f):
                raise UserError(
                    f"{f.name}={'T' if value else 'F'} needs a car in the {f.lane} lane, which lane {lane} of a "
                    f"{n_lanes}-lane road does not have",
                    where=where,
                    hint=f"regions of a lane that does not exist are empty: {f.name}={'T' if _empty_value(f) else 'F'}",
                )
        out[f.name] = value
    return {k: out[k] for k in (order or names)}


@dataclass(frozen=True, slots=True)
class _Car:
    fluent: str
    lane_offset: int
    x_rel_m: float  # its spot at the first decision, from the ego's centre [m]
    speed_mps: float
    jitter_m: float = 0.0  # off the spot along the road [m]


def _needs_car(f: voc.RegionFluent, value: bool) -> bool:
    return value != _empty_value(f)


def _must_be_empty(f: voc.RegionFluent, value: bool) -> bool:
    """No car at all may be in the region (a slower/closing fluent that is false allows one at the right speed)."""
    return f.holds in ("free", "occupied") and value == _empty_value(f)


def _holds(f: voc.RegionFluent, cars: Sequence[_Car], ego_mps: float, lane: int, n_lanes: int, w: float) -> bool:
    x = [c.x_rel_m for c in cars]
    y = [c.lane_offset * w for c in cars]
    vx = [c.speed_mps - ego_mps for c in cars]
    return voc.region_holds(f, x, y, vx, ego_lane=lane, n_lanes=n_lanes, lane_width_m=w)


def _spot(f: voc.RegionFluent, empty: Sequence[voc.RegionFluent], reach_m: float) -> float | None:
    """The point of f's region farthest from its ends and from the regions that must stay empty."""
    best: tuple[float, float] | None = None
    centre = (f.from_m + f.to_m) / 2
    for x in np.arange(f.from_m, f.to_m + 1e-9, 0.5):
        clearance = min(x - f.from_m, f.to_m - x)
        for e in empty:
            if e.from_m - clearance < x < e.to_m + clearance:
                clearance = min(clearance, max(e.from_m - x, x - e.to_m))
        if clearance < reach_m:
            continue
        key = (clearance, -abs(x - centre))
        if best is None or key > (best[0], -abs(best[1] - centre)):
            best = (clearance, float(x))
    return None if best is None else best[1]


def _speed_interval(
    x_rel_m: float, lane_offset: int, state: Mapping[str, bool], vocabulary: voc.Vocabulary, ego_mps: float
) -> tuple[float, float]:
    """The speeds [m/s] a car at this spot may have so that every fluent whose region holds it keeps its value."""
    lo, hi = 0.5, ego_mps + 15.0
    for f in vocabulary.region_fluents:
        if f.lane_offset != lane_offset or not f.from_m <= x_rel_m <= f.to_m:
            continue
        value = state[f.name]
        if f.by_mps is not None:
            if value:
                hi = min(hi, ego_mps - f.by_mps - SPEED_MARGIN_MPS)
            else:
                lo = max(lo, ego_mps - f.by_mps + SPEED_MARGIN_MPS)
        if f.ttc_s is not None:
            gap_m = max(abs(x_rel_m) - voc.CAR_LENGTH_M, 0.0) + POSITION_MARGIN_M
            closing_mps = gap_m / f.ttc_s  # the least closing speed that reaches the ego within ttc_s
            if x_rel_m >= 0:  # ahead: closing = slower
                if value:
                    hi = min(hi, ego_mps - closing_mps - SPEED_MARGIN_MPS)
                else:
                    lo = max(lo, ego_mps - max(closing_mps - 2 * SPEED_MARGIN_MPS, 0.0))
            elif value:
                lo = max(lo, ego_mps + closing_mps + SPEED_MARGIN_MPS)
            else:
                hi = min(hi, ego_mps + max(closing_mps - 2 * SPEED_MARGIN_MPS, 0.0))
    return lo, hi


def _robust(
    vocabulary: voc.Vocabulary,
    state: Mapping[str, bool],
    cars: Sequence[_Car],
    ego_mps: float,
    lane: int,
    n_lanes: int,
    w: float,
    reach_m: float,
) -> bool:
    """Every region fluent keeps its value with any one car moved to the extremes of the margins."""
    moves = np.array(
        list(
            itertools.product(
                (-reach_m, 0.0, reach_m),
                (-LATERAL_MARGIN_M, 0.0, LATERAL_MARGIN_M),
                (-SPEED_MARGIN_MPS / 2, 0.0, SPEED_MARGIN_MPS / 2),
            )
        )
    )  # (27, 3): along the road [m], across [m], in speed [m/s]
    x = np.array([c.x_rel_m for c in cars])
    y = np.array([c.lane_offset * w for c in cars])
    vx = np.array([c.speed_mps - ego_mps for c in cars])
    for f in vocabulary.region_fluents:
        hits = voc.region_hits(f, x, y, vx, ego_lane=lane, n_lanes=n_lanes, lane_width_m=w)
        if voc.holds_given(f, bool(hits.any())) != state[f.name]:
            return False
        for i in range(len(cars)):
            others = bool(np.delete(hits, i).any())
            dx, dy, dv = moves[:, 0], moves[:, 1], moves[:, 2]
            moved = voc.region_hits(f, x[i] + dx, y[i] + dy, vx[i] + dv, ego_lane=lane, n_lanes=n_lanes, lane_width_m=w)
            if any(voc.holds_given(f, others or bool(m)) != state[f.name] for m in moved):
                return False
    return True


def place(
    vocabulary: voc.Vocabulary,
    state: Mapping[str, bool],
    band: Band,
    road: RoadGeometry,
    rng: np.random.Generator,
    *,
    lane: int = 0,
    first_decision_s: float = 1.0,
    ego_start_x_m: float = 80.0,
    jitter_m: float = 2.0,
    ego_type: vtypes.VehicleType | None = None,
    where: str = "--state",
) -> Scenario:
    """The scenario whose cars make ``state`` (every fluent, see :func:`complete`) hold at the first decision.

    Args:
        rng: the episode's ``"scenario"`` stream; it draws, for each region fluent in
            the vocabulary's order, a speed (uniform in the band) and a jitter.
        lane: the ego's lane (0 = rightmost).
        ego_type: the ego's vehicle type (its size); default: the project road's.

    Raises:
        UserError: the state cannot be placed robustly (see the module docstring).
    """
    ego_type = ego_type or vtypes.ego()
    low, high = band.speed_mps
    cruise = band.ego_cruise_mps
    w = road.lane_width_m
    reach_m = jitter_m + POSITION_MARGIN_M
    regions = vocabulary.region_fluents
    cars: list[_Car] = []
    for f in regions:
        speed = float(rng.uniform(low, high))
        jitter = float(rng.uniform(-jitter_m, jitter_m))
        value = state[f.name]
        if not _needs_car(f, value) or _holds(f, cars, cruise, lane, road.n_lanes, w) == value:
            continue
        empty = [e for e in regions if e.lane == f.lane and _must_be_empty(e, state[e.name])]
        x_rel = _spot(f, empty, reach_m)
        if x_rel is None:
            raise _unplaceable(state, f, "its region is too short, or overlaps one that must stay empty", where)
        lo, hi = _speed_interval(x_rel, f.lane_offset, state, vocabulary, cruise)
        if lo > hi:
            raise _unplaceable(state, f, "no speed of a car there makes every fluent of its region hold", where)
        taken = [c for c in cars if c.lane_offset == f.lane_offset and abs(c.x_rel_m - x_rel) < MIN_SPACING_M]
        if taken:
            raise _unplaceable(state, f, f"its car would be too close to the one placed for {taken[0].fluent}", where)
        cars.append(_Car(f.name, f.lane_offset, x_rel, min(max(speed, lo), hi), jitter))
    if not _robust(vocabulary, state, cars, cruise, lane, road.n_lanes, w, reach_m):
        raise UserError(
            f"the state {state_text(state)} cannot be placed robustly in lane {lane}",
            where=where,
            hint="its regions are too close together for the placement margins; use other region extents",
        )
    x0 = road.x_start_m + ego_start_x_m
    ego = ego_start(road, lane, x0, cruise, ego_type)
    placed = []
    for c in cars:
        # Where the car must start so that it is at its (jittered) spot at first_decision_s.
        drift_m = (cruise - c.speed_mps) * first_decision_s
        placed.append(
            ScenarioCar(
                id=f"car_{c.fluent}",
                region=c.fluent,
                lane=lane + c.lane_offset,
                x_m=x0 + c.x_rel_m + c.jitter_m + drift_m,
                speed_mps=c.speed_mps,
            )
        )
    config = "".join("T" if v else "F" for v in state.values())
    return Scenario(config=config, band=band, ego_start=ego, ego_cruise_mps=cruise, cars=tuple(placed))


def _unplaceable(state: Mapping[str, bool], f: voc.RegionFluent, why: str, where: str) -> UserError:
    return UserError(
        f"the state {state_text(state)} cannot be placed: {f.name}={'T' if state[f.name] else 'F'} needs a car, "
        f"but {why}",
        where=where,
        hint="choose another state, or widen the fluent's region in the vocabulary",
    )
