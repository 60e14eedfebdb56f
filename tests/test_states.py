"""Scenarios from a state: cars placed so that any vocabulary's fluents hold at the first decision."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ego_sim import states
from ego_sim import vocabulary as voc
from ego_sim.errors import UserError
from ego_sim.paths import RULES_DIR
from ego_sim.spec import BANDS
from ego_sim.traffic.net import net_path, read_road

FIRST_DECISION_S = 1.0


def _all(v: voc.Vocabulary, lane: int, n_lanes: int) -> list[dict[str, bool]]:
    out = []
    for bits in itertools.product([True, False], repeat=len(v.region_fluents)):
        given = dict(zip([f.name for f in v.region_fluents], bits, strict=True))
        try:
            out.append(states.complete(v, given, lane=lane, n_lanes=n_lanes))
        except UserError:
            continue
    return out


def _at_first_decision(v: voc.Vocabulary, scenario: states.Scenario, lane: int, n_lanes: int) -> dict[str, bool]:
    """Ground truth at the first decision, every car and the ego keeping its initial speed."""
    road = read_road(net_path(lanes=n_lanes))
    ego_x = scenario.ego_start.x_m + scenario.ego_cruise_mps * FIRST_DECISION_S
    x = np.array([c.x_m + c.speed_mps * FIRST_DECISION_S - ego_x for c in scenario.cars])
    y = np.array([road.lane_center_y_m[c.lane] - road.lane_center_y_m[lane] for c in scenario.cars])
    vx = np.array([c.speed_mps - scenario.ego_cruise_mps for c in scenario.cars])
    return voc.evaluate(v, x, y, vx, ego_lane=lane, n_lanes=n_lanes, lane_width_m=road.lane_width_m)


@pytest.mark.parametrize(("name", "n_lanes"), [("three_lane", 3), ("lanes_2", 2), ("lanes_2_left", 2), ("driving", 2)])
def test_every_placeable_state_holds_at_the_first_decision(name: str, n_lanes: int) -> None:
    v = voc.for_rules(RULES_DIR / f"{name}.pl")
    road = read_road(net_path(lanes=n_lanes))
    for lane in range(n_lanes):
        for state in _all(v, lane, n_lanes):
            for band in BANDS.values():
                if name == "three_lane" and state["free_N"] and state["slower_N"]:
                    continue  # a slower car ahead with nobody ahead: not placeable (below)
                scenario = states.place(v, state, band, road, np.random.default_rng(7), lane=lane)
                assert _at_first_decision(v, scenario, lane, n_lanes) == state
                assert scenario.ego_start.y_m == road.lane_center_y_m[lane]
                assert all(0 <= c.lane < n_lanes for c in scenario.cars)


def test_placeable_states_of_the_three_lane_model() -> None:
    """In an outer lane the other side's three regions are empty; a slower car ahead needs a car ahead."""
    v = voc.for_rules(RULES_DIR / "three_lane.pl")
    road = read_road(net_path(lanes=3))
    counts = []
    for lane in range(3):
        placed = 0
        for state in _all(v, lane, 3):
            try:
                states.place(v, state, BANDS["fast"], road, np.random.default_rng(0), lane=lane)
                placed += 1
            except UserError:
                assert state["free_N"]
                assert state["slower_N"]
        counts.append(placed)
    assert counts == [3 * 8, 3 * 8 * 8, 3 * 8]


def test_speeds_follow_slower_fluents() -> None:
    v = voc.for_rules(RULES_DIR / "three_lane.pl")
    road = read_road(net_path(lanes=3))
    base = {f.name: True for f in v.region_fluents} | {"free_N": False}
    for slower in (True, False):
        state = states.complete(v, base | {"slower_N": slower}, lane=1, n_lanes=3)
        scenario = states.place(v, state, BANDS["fast"], road, np.random.default_rng(3), lane=1)
        (car,) = scenario.cars
        assert car.lane == 1
        gap = scenario.ego_cruise_mps - car.speed_mps
        if slower:
            assert gap >= 1.5 + states.SPEED_MARGIN_MPS - 1e-9
        else:
            assert gap <= 1.5 - states.SPEED_MARGIN_MPS + 1e-9


def test_the_same_seed_places_the_same_cars() -> None:
    v = voc.for_rules(RULES_DIR / "lanes_2.pl")
    road = read_road(net_path(lanes=2))
    state = states.complete(
        v, {"free_NE": False, "free_NW": False, "free_SW": False, "free_W": True}, lane=0, n_lanes=2
    )
    a = states.place(v, state, BANDS["slow"], road, np.random.default_rng(11))
    b = states.place(v, state, BANDS["slow"], road, np.random.default_rng(11))
    c = states.place(v, state, BANDS["slow"], road, np.random.default_rng(12))
    assert a == b
    assert a != c
    assert [car.region for car in a.cars] == ["free_NE", "free_NW", "free_SW"]


def test_parse_and_refusals() -> None:
    assert states.parse_state("free_N=F, free_W=t,x=1") == {"free_N": False, "free_W": True, "x": True}
    assert states.state_text({"a": True, "b": False}) == "a=T,b=F"
    for bad in ("free_N", "free_N=maybe", "=T", "a=T,a=F"):
        with pytest.raises(UserError):
            states.parse_state(bad)
    v = voc.for_rules(RULES_DIR / "three_lane.pl")
    region = {f.name: True for f in v.region_fluents}
    with pytest.raises(UserError, match="does not give free_SE, slower_N") as info:
        states.complete(v, {k: t for k, t in region.items() if k not in ("free_SE", "slower_N")}, lane=1, n_lanes=3)
    assert info.value.where == "--state"
    with pytest.raises(UserError, match="contradicts --lane 1"):
        states.complete(v, region | {"in_right_lane": True}, lane=1, n_lanes=3)
    with pytest.raises(UserError, match="has no fluent free_X"):
        states.complete(v, region | {"free_X": True}, lane=1, n_lanes=3)
    with pytest.raises(UserError, match="free_E=F needs a car in the right lane"):
        states.complete(v, region | {"free_E": False}, lane=0, n_lanes=3)
    full = states.complete(v, region | {"slower_N": False}, lane=1, n_lanes=3, order=["in_left_lane", "free_N"])
    assert full == {"in_left_lane": False, "free_N": True}
    impossible = states.complete(v, region | {"slower_N": True}, lane=1, n_lanes=3)
    with pytest.raises(UserError, match="slower_N=T needs a car"):
        states.place(v, impossible, BANDS["fast"], read_road(net_path(lanes=3)), np.random.default_rng(0), lane=1)
