"""The traffic bridge against real SUMO (libsumo): conversions, the ego twin, car-following, collisions, output.

libsumo runs one simulation per process; each test opens and closes its own
``Traffic`` (close() then a new start works in one process, which the
``test_one_simulation_per_process`` test checks).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import libsumo
import numpy as np
import pytest

from ego_sim.errors import EpisodeError, UserError
from ego_sim.traffic import sim
from ego_sim.traffic.conventions import (
    EGO_ID,
    SHADOW_ID,
    centre_from_front,
    front_from_centre,
    heading_from_sumo_angle,
    sumo_angle_from_heading,
)
from ego_sim.traffic.net import ensure_net
from ego_sim.traffic.sim import Traffic
from ego_sim.traffic.twin import overlapped_lane
from ego_sim.types import EgoPose, RoadGeometry, VehicleState

DT_S = 0.05
LENGTH_M = 4.5
WIDTH_M = 1.8


def pose(x_m: float, y_m: float, heading_rad: float = 0.0, speed_mps: float = 10.0) -> EgoPose:
    return EgoPose(x_m, y_m, heading_rad, speed_mps, 0.0, LENGTH_M, WIDTH_M)


@pytest.fixture
def traffic() -> Iterator[Traffic]:
    with Traffic(ensure_net(), seed=11, step_length_s=DT_S) as t:
        yield t


def by_id(states: tuple[VehicleState, ...]) -> dict[str, VehicleState]:
    return {s.id: s for s in states}


# ---------------------------------------------------------------- conventions and geometry (no SUMO)


@pytest.mark.parametrize(
    ("angle_deg", "heading_rad"),
    [
        (90.0, 0.0),
        (0.0, math.pi / 2),
        (180.0, -math.pi / 2),
        (270.0, math.pi),
        (45.0, math.pi / 4),
        (135.0, -math.pi / 4),
    ],
)
def test_sumo_angle_to_heading(angle_deg: float, heading_rad: float) -> None:
    assert heading_from_sumo_angle(angle_deg) == pytest.approx(heading_rad)
    assert sumo_angle_from_heading(heading_rad) == pytest.approx(angle_deg % 360.0)


def test_angle_round_trip() -> None:
    for h in np.linspace(-math.pi + 1e-6, math.pi, 37):
        assert heading_from_sumo_angle(sumo_angle_from_heading(float(h))) == pytest.approx(float(h))


def test_front_bumper_is_half_a_length_ahead_of_the_centre() -> None:
    assert front_from_centre(10.0, -4.8, 0.0, 4.5) == pytest.approx((12.25, -4.8))
    assert front_from_centre(0.0, 0.0, math.pi / 2, 4.0) == pytest.approx((0.0, 2.0))
    for h in (-2.0, 0.3, 3.0):
        assert centre_from_front(*front_from_centre(5.0, -1.0, h, 4.5), h, 4.5) == pytest.approx((5.0, -1.0))


ROAD = RoadGeometry(edge_id="road", x_start_m=0.0, x_end_m=3000.0, lane_center_y_m=(-4.8, -1.6), lane_width_m=3.2)


@pytest.mark.parametrize(
    ("y_m", "heading_rad", "lane"),
    [
        (-4.8, 0.0, None),  # centred in lane 0: 0.7 m from both borders
        (-1.6, 0.0, None),  # centred in lane 1
        (-3.5, 0.0, 1),  # 0.6 m of its left side in lane 1
        (-2.6, 0.0, 0),  # 0.3 m of its right side in lane 0
        (-4.8, 0.5, 1),  # centred in lane 0 but turned left: its front-left corner reaches lane 1
        (-3.3, 0.3, 0),  # front bumper in lane 1 (the twin's lane then), most of it still in lane 0
    ],
)
def test_the_shadow_goes_on_the_lane_the_footprint_reaches_deepest_into(
    y_m: float, heading_rad: float, lane: int | None
) -> None:
    assert overlapped_lane(ROAD, pose(100.0, y_m, heading_rad), LENGTH_M, WIDTH_M) == lane


# ---------------------------------------------------------------- conversions and the twin


def test_states_are_centres_half_a_length_behind_sumos_front_bumper(traffic: Traffic) -> None:
    road = traffic.road
    traffic.add_car("a", lane=0, x_m=100.0, speed_mps=8.0)
    traffic.add_car("b", lane=1, x_m=140.0, speed_mps=6.0)
    traffic.add_ego(pose(60.0, road.lane_center_y_m[0] + 0.6, heading_rad=0.12, speed_mps=7.0))
    first = by_id(traffic.step())
    assert set(first) == {"a", "b"}  # the ego twin is not among the others
    # inserted where asked: centre at x_m in the lane's centre line
    assert first["a"].x_m == pytest.approx(100.0, abs=0.01)
    assert first["a"].y_m == pytest.approx(road.lane_center_y_m[0], abs=0.01)
    assert first["b"].x_m == pytest.approx(140.0, abs=0.01)
    assert first["b"].lane == 1
    for _ in range(40):
        for s in traffic.step():
            fx, fy = libsumo.vehicle.getPosition(s.id)  # SUMO's own front-bumper position
            assert s.x_m + s.length_m / 2 * math.cos(s.heading_rad) == pytest.approx(fx, abs=0.01)
            assert s.y_m + s.length_m / 2 * math.sin(s.heading_rad) == pytest.approx(fy, abs=0.01)
            assert s.heading_rad == pytest.approx(heading_from_sumo_angle(libsumo.vehicle.getAngle(s.id)))
            assert s.speed_mps == pytest.approx(libsumo.vehicle.getSpeed(s.id))
            assert (s.length_m, s.width_m) == (LENGTH_M, WIDTH_M)
            assert s.lane == libsumo.vehicle.getLaneIndex(s.id)
    twin = traffic.ego_twin_state()
    assert twin is not None
    fx, fy = libsumo.vehicle.getPosition(EGO_ID)
    assert twin.x_m + LENGTH_M / 2 * math.cos(twin.heading_rad) == pytest.approx(fx, abs=0.01)
    assert twin.y_m + LENGTH_M / 2 * math.sin(twin.heading_rad) == pytest.approx(fy, abs=0.01)


def test_ego_twin_is_where_it_was_moved_every_step(traffic: Traffic) -> None:
    road = traffic.road
    y0, y1 = road.lane_center_y_m[0], road.lane_center_y_m[1]
    x, speed = 50.0, 9.0
    traffic.add_ego(pose(x, y0, speed_mps=speed))
    traffic.step()
    for k in range(200):
        # a lane change to the left and back: y follows a smooth S, heading its slope
        t = k * DT_S
        y = y0 + (y1 - y0) * math.sin(math.pi * t / 10.0) ** 2
        dy_dt = (y1 - y0) * math.pi / 10.0 * math.sin(2 * math.pi * t / 10.0)
        heading = math.atan2(dy_dt, speed)
        x += speed * DT_S
        target = pose(x, y, heading_rad=heading, speed_mps=speed)
        traffic.move_ego(target)
        others = traffic.step()
        twin = traffic.ego_twin_state()
        assert twin is not None
        assert math.hypot(twin.x_m - target.x_m, twin.y_m - target.y_m) < 0.03
        assert twin.heading_rad == pytest.approx(heading, abs=1e-3)
        assert twin.speed_mps == pytest.approx(speed)
        assert twin.lane == road.lane_of(y + LENGTH_M / 2 * math.sin(heading))  # SUMO's: under the front bumper
        assert all(s.id not in (EGO_ID, SHADOW_ID) for s in others)


def test_follower_brakes_for_the_twin_and_neither_hits_nor_overtakes_it(traffic: Traffic) -> None:
    y0 = traffic.road.lane_center_y_m[0]
    x, speed = 100.0, 10.0
    traffic.add_ego(pose(x, y0, speed_mps=speed))
    traffic.add_car("f", lane=0, x_m=x - 20.0, speed_mps=10.0, keep_lane=True)
    traffic.step()
    min_gap_m, min_speed = math.inf, math.inf
    for k in range(400):
        if k * DT_S > 2.0:
            speed = max(2.0, speed - 4.0 * DT_S)  # the twin brakes at 4 m/s^2 from 10 to 2 m/s
        x += speed * DT_S
        traffic.move_ego(pose(x, y0, speed_mps=speed))
        f = by_id(traffic.step())["f"]
        gap_m = (x - LENGTH_M / 2) - (f.x_m + f.length_m / 2)
        min_gap_m, min_speed = min(min_gap_m, gap_m), min(min_speed, f.speed_mps)
        assert traffic.collisions() == []
        assert f.lane == 0
        assert f.x_m < x
        # SUMO's drivers see the twin as f's leader; getLeader measures from f's front bumper plus its minGap
        leader, sumo_gap_m = libsumo.vehicle.getLeader("f", 200.0)
        assert (leader, sumo_gap_m + libsumo.vehicle.getMinGap("f")) == ("ego", pytest.approx(gap_m, abs=0.01))
    assert min_gap_m > 0.5
    assert min_speed < 2.2  # it slowed down to the twin's 2 m/s


def test_drivers_see_a_twin_that_reaches_into_their_lane(traffic: Traffic) -> None:
    """A twin half across the lane border: the car behind in the next lane brakes for it (the shadow)."""
    road = traffic.road
    y = road.lane_borders_y_m(0)[1] - 0.3  # centre in lane 0, left side 0.6 m into lane 1
    x = 100.0
    traffic.add_ego(pose(x, y, speed_mps=5.0))
    traffic.add_car("left", lane=1, x_m=60.0, speed_mps=10.0)
    traffic.add_car("right", lane=0, x_m=50.0, speed_mps=10.0)
    min_left = min_right = math.inf
    for _ in range(300):
        x += 5.0 * DT_S
        traffic.move_ego(pose(x, y, speed_mps=5.0))
        cars = by_id(traffic.step())
        assert set(cars) == {"left", "right"}
        assert traffic.collisions() == []
        min_left = min(min_left, cars["left"].speed_mps)
        min_right = min(min_right, cars["right"].speed_mps)
        assert cars["left"].x_m < x
        assert cars["right"].x_m < x
    assert min_left < 5.5
    assert min_right < 5.5
    # back inside lane 0: the shadow goes, and the left car passes
    y = road.lane_center_y_m[0]
    for _ in range(300):
        x += 5.0 * DT_S
        traffic.move_ego(pose(x, y, speed_mps=5.0))
        cars = by_id(traffic.step())
    assert cars["left"].x_m > x + 10.0


def test_keep_lane_car_stays_in_its_lane_and_a_free_one_overtakes(traffic: Traffic) -> None:
    road = traffic.road
    traffic.add_car("slow", lane=0, x_m=100.0, speed_mps=3.0)
    traffic.add_car("kept", lane=0, x_m=70.0, speed_mps=10.0, keep_lane=True)
    traffic.add_car("slow2", lane=0, x_m=400.0, speed_mps=3.0)
    traffic.add_car("free", lane=0, x_m=370.0, speed_mps=10.0, keep_lane=False)
    free_lanes = set()
    for _ in range(600):
        cars = by_id(traffic.step())
        assert cars["kept"].lane == 0
        assert cars["kept"].y_m == pytest.approx(road.lane_center_y_m[0], abs=1e-6)
        assert cars["kept"].x_m < cars["slow"].x_m
        free_lanes.add(cars["free"].lane)
    assert cars["kept"].speed_mps == pytest.approx(3.0, abs=0.1)  # it follows instead
    assert 1 in free_lanes  # the same car without keep_lane overtakes
    assert cars["free"].x_m > cars["slow2"].x_m
    assert traffic.collisions() == []


def test_a_collision_between_sumo_cars_is_reported(traffic: Traffic) -> None:
    traffic.add_car("stopped", lane=0, x_m=100.0, speed_mps=0.0)
    traffic.add_car("rammer", lane=0, x_m=60.0, speed_mps=10.0)
    traffic.command_speed("rammer", 10.0, checked=False)  # drives on regardless of what is ahead
    reported = []
    for _ in range(120):
        traffic.step()
        reported += traffic.collisions()
        assert traffic.lost_vehicles() == []
    assert reported, "SUMO reported no collision"
    first = reported[0]
    assert (first.collider, first.victim) == ("rammer", "stopped")
    # 40 m centre to centre, 4.5 m car length, closing at 10 m/s from the step after insertion
    # (a car does not move in the step SUMO inserts it): contact at about 0.05 + 3.55 s
    assert first.time_s == pytest.approx(DT_S + (40.0 - LENGTH_M) / 10.0, abs=1.5 * DT_S)
    assert first.kind == "collision"


def test_arrival_at_the_road_end_is_not_lost(traffic: Traffic) -> None:
    road = traffic.road
    traffic.add_car("leaving", lane=1, x_m=road.x_end_m - 20.0, speed_mps=10.0)
    gone_at = None
    for k in range(60):
        cars = by_id(traffic.step())
        assert traffic.lost_vehicles() == []
        if "leaving" not in cars and gone_at is None:
            gone_at = k
    assert gone_at is not None  # it left the road after about 1.8 s


# ---------------------------------------------------------------- flows and determinism


def _flow_run(seed: int, steps: int, **kwargs: object) -> list[tuple[VehicleState, ...]]:
    with Traffic(ensure_net(), seed=seed, step_length_s=DT_S, **kwargs) as t:  # type: ignore[arg-type]
        y0 = t.road.lane_center_y_m[0]
        x = 300.0
        t.add_ego(pose(x, y0, speed_mps=6.0))
        t.add_flows(20.0, (5.0, 10.0), np.random.default_rng(seed))
        out = []
        for _ in range(steps):
            x += 6.0 * DT_S
            t.move_ego(pose(x, y0, speed_mps=6.0))
            out.append(t.step())
        return out


def test_same_seed_same_states_and_flows_hold_their_density() -> None:
    a = _flow_run(3, 300)
    b = _flow_run(3, 300)
    assert a == b
    c = _flow_run(4, 300)
    assert a[0] != c[0]
    first = a[0]
    per_lane = [sum(1 for s in first if s.lane == lane) for lane in (0, 1)]
    # 20 veh/km/lane over 3 km, less the ego's clearance: about 60 a lane
    for n in per_lane:
        assert 52 <= n <= 62
    ids = {s.id for s in a[-1]}
    assert any(i.startswith("flow.") for i in ids)  # the inflow feeds the road
    assert all(s.speed_mps >= 0 for s in a[-1])


def test_flows_alone_do_not_collide_and_lose_nothing() -> None:
    with Traffic(ensure_net(), seed=2, step_length_s=DT_S) as t:
        t.add_flows(30.0, (3.5, 10.0), np.random.default_rng(2))
        for _ in range(600):
            t.step()
            assert t.collisions() == []
            assert t.lost_vehicles() == []


def test_flows_brake_for_a_standing_twin_and_do_not_hit_it() -> None:
    with Traffic(ensure_net(), seed=9, step_length_s=DT_S) as t:
        y0 = t.road.lane_center_y_m[0]
        t.add_ego(pose(500.0, y0, speed_mps=0.0))
        t.add_flows(30.0, (5.0, 10.0), np.random.default_rng(9))
        for _ in range(300):
            t.move_ego(pose(500.0, y0, speed_mps=0.0))
            cars = t.step()
            assert t.collisions() == []
            for c in cars:
                if c.lane == 0 and c.x_m < 500.0:
                    assert c.x_m + c.length_m / 2 < 500.0 - LENGTH_M / 2  # behind the twin's rear bumper


def test_view_range_returns_the_cars_near_the_twin() -> None:
    full = _flow_run(5, 40)[-1]
    near = _flow_run(5, 40, view_range_m=60.0)[-1]
    near_ids = {s.id for s in near}
    assert near_ids
    assert near_ids < {s.id for s in full}
    ego_front_x = 300.0 + 40 * 6.0 * DT_S + LENGTH_M / 2
    for s in full:
        d = math.hypot(s.x_m + s.length_m / 2 - ego_front_x, s.y_m - (-4.8))
        if d < 55.0:
            assert s.id in near_ids
        if d > 65.0:
            assert s.id not in near_ids
    assert set(near) <= set(full)  # the same records, not an approximation


def test_bad_arguments_are_user_errors(traffic: Traffic) -> None:
    with pytest.raises(UserError, match="add_ego first"):
        traffic.move_ego(pose(100.0, -4.8))
    traffic.add_car("a", lane=0, x_m=100.0, speed_mps=5.0)
    with pytest.raises(UserError, match="already used"):
        traffic.add_car("a", lane=1, x_m=200.0, speed_mps=5.0)
    with pytest.raises(UserError, match="already used"):
        traffic.add_car(EGO_ID, lane=1, x_m=200.0, speed_mps=5.0)
    with pytest.raises(UserError, match="lane 2"):
        traffic.add_car("b", lane=2, x_m=100.0, speed_mps=5.0)
    with pytest.raises(UserError, match="off the road"):
        traffic.add_car("c", lane=0, x_m=-50.0, speed_mps=5.0)
    with pytest.raises(UserError, match="vehicle type"):
        traffic.add_car("d", lane=0, x_m=300.0, speed_mps=5.0, vtype="truck")
    with pytest.raises(UserError, match="density"):
        traffic.add_flows(0.0, (5.0, 10.0), np.random.default_rng(0))
    with pytest.raises(UserError, match="speed range"):
        traffic.add_flows(10.0, (10.0, 5.0), np.random.default_rng(0))


def test_one_simulation_per_process() -> None:
    net = ensure_net()
    first = Traffic(net, seed=1)
    try:
        with pytest.raises(EpisodeError, match="one simulation per process"):
            Traffic(net, seed=2)
    finally:
        first.close()
    first.close()  # twice is harmless
    with Traffic(net, seed=2) as again:  # close() then a new start works
        again.add_car("a", lane=0, x_m=50.0, speed_mps=5.0)
        assert [s.id for s in again.step()] == ["a"]
        assert again.time_s == pytest.approx(DT_S)
    with pytest.raises(EpisodeError, match="closed"):
        again.step()


def test_the_xml_parser_stays_set_up_from_the_first_run_on() -> None:
    """The process's first SUMO run holds Xerces-C set up (libsumo's close would tear it down), found
    in the library libsumo loaded; the runs after it start, read the net and insert cars as before."""
    net = ensure_net()

    def run() -> list[VehicleState]:
        with Traffic(net, seed=5) as t:
            t.add_car("a", lane=0, x_m=50.0, speed_mps=5.0)
            return [s for _ in range(20) for s in t.step()]

    first = run()
    assert sim._xerces_held == [True]
    assert run() == first


def test_twin_off_the_road_is_still_where_it_was_moved(traffic: Traffic) -> None:
    road = traffic.road
    traffic.add_ego(pose(road.x_end_m - 10.0, road.lane_center_y_m[0], speed_mps=10.0))
    traffic.step()
    for x, y in ((road.x_end_m + 5.0, road.lane_center_y_m[0]), (500.0, road.right_edge_y_m - 3.0)):
        traffic.move_ego(pose(x, y))
        traffic.step()
        twin = traffic.ego_twin_state()
        assert twin is not None
        assert (twin.x_m, twin.y_m) == (pytest.approx(x, abs=0.01), pytest.approx(y, abs=0.01))
        assert twin.lane == -1  # on no lane of the road
        assert traffic.lost_vehicles() == []


@pytest.mark.parametrize("duration_s", [0.0, 3.0])
def test_a_commanded_lane_change_takes_the_runs_lane_change_duration(duration_s: float) -> None:
    with Traffic(ensure_net(), seed=11, step_length_s=DT_S, lane_change_duration_s=duration_s) as t:
        x0 = t.road.x_start_m + 50.0
        y0, y1 = t.road.lane_center_y_m
        t.add_car("c", lane=0, x_m=x0, speed_mps=10.0)
        t.step()
        t.change_lane("c", 1)
        ys = [by_id(t.step())["c"].y_m for _ in range(80)]
    if duration_s == 0.0:
        assert ys[0] == pytest.approx(y1)  # it jumps within one step
    else:
        # It crosses: half-way about half the duration in, within 0.3 m of the target lane's centre after the
        # duration (the last part, as SUMO reports the centre of a car turning back straight, slower).
        half = next(k for k, y in enumerate(ys) if y > (y0 + y1) / 2) * DT_S
        assert half == pytest.approx(duration_s / 2, abs=0.3)
        assert ys[round(duration_s / DT_S)] == pytest.approx(y1, abs=0.3)
        assert ys[round(duration_s / 2 / DT_S)] < y1 - 1.0
        assert all(b >= a - 1e-9 for a, b in itertools.pairwise(ys))
    assert ys[-1] == pytest.approx(y1, abs=0.05)
