"""The what-if traffic planner without SUMO: fill positions, safe start speeds, inflow arrivals."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from ego_sim.errors import UserError
from ego_sim.traffic.flows import (
    HEADWAY_SPREAD,
    SAFE_SPEED_MARGIN,
    CarType,
    Inflow,
    PlannedCar,
    check_flow,
    krauss_safe_speed_mps,
    plan_fill,
)
from ego_sim.types import EgoPose, RoadGeometry

# The road and car type of sumo_net/ (road.edg.xml, vtypes.add.xml).
ROAD = RoadGeometry(edge_id="road", x_start_m=0.0, x_end_m=3000.0, lane_center_y_m=(-4.8, -1.6), lane_width_m=3.2)
CAR = CarType(length_m=4.5, min_gap_m=2.5, decel_mps2=4.5, tau_s=1.0)
BAND = (5.0, 10.0)


def ego(x_m: float, lane: int = 0, speed_mps: float = 8.0) -> EgoPose:
    return EgoPose(x_m, ROAD.lane_center_y_m[lane], 0.0, speed_mps, 0.0, 4.5, 1.8)


def fill(density: float, seed: int = 0, ego_pose: EgoPose | None = None, clearance_m: float = 20.0) -> list[PlannedCar]:
    rng = np.random.default_rng(seed)
    return plan_fill(ROAD, density, BAND, rng, CAR, ego=ego_pose, ego_clearance_m=clearance_m)[0]


def by_lane(plan: list[PlannedCar]) -> dict[int, list[PlannedCar]]:
    lanes: dict[int, list[PlannedCar]] = {}
    for c in plan:
        lanes.setdefault(c.lane, []).append(c)
    return lanes


# ---------------------------------------------------------------- car type and Krauss


def test_jam_density_is_one_car_per_length_plus_min_gap() -> None:
    assert CAR.jam_density_veh_per_km == pytest.approx(1000.0 / 7.0)  # 4.5 m + 2.5 m


def test_krauss_safe_speed_by_hand() -> None:
    # Standing leader, 10 m gap, b = 4.5 m/s^2, tau = 1 s: -4.5 + sqrt(4.5^2 + 2 * 4.5 * 10) = -4.5 + 10.5
    assert krauss_safe_speed_mps(10.0, 0.0, CAR) == pytest.approx(6.0)
    # ... and at 6 m/s the car stops within the gap: reaction distance 6 m + braking 36 / 9 = 4 m
    assert 6.0 * CAR.tau_s + 6.0**2 / (2 * CAR.decel_mps2) == pytest.approx(10.0)
    assert krauss_safe_speed_mps(0.0, 0.0, CAR) == 0.0
    assert krauss_safe_speed_mps(-3.0, 0.0, CAR) == 0.0  # overlap counts as no gap
    # no gap behind a leader at v: -tau b + sqrt((tau b)^2 + v^2) < v
    assert 0.0 < krauss_safe_speed_mps(0.0, 10.0, CAR) < 10.0
    assert krauss_safe_speed_mps(math.inf, 0.0, CAR) == math.inf  # no leader


@pytest.mark.parametrize(
    ("density", "band", "match"),
    [(0.0, BAND, "density"), (-5.0, BAND, "density"), (143.0, BAND, "density"), (20.0, (10.0, 5.0), "speed range")],
)
def test_bad_flows_are_user_errors(density: float, band: tuple[float, float], match: str) -> None:
    with pytest.raises(UserError, match=match):
        check_flow(density, band, CAR)


# ---------------------------------------------------------------- filling the road


@pytest.mark.parametrize("density", [5.0, 20.0, 60.0, 100.0, 140.0])
def test_fill_holds_the_density_and_no_two_cars_are_closer_than_min_gap(density: float) -> None:
    plan = fill(density, seed=3)
    lanes = by_lane(plan)
    assert set(lanes) == {0, 1}
    for cars in lanes.values():
        # density x usable length (the road less one car length at each end), give or take one car
        assert len(cars) == pytest.approx(density * (ROAD.length_m - 2 * CAR.length_m) / 1000.0, abs=1.5)
        xs = [c.x_m for c in cars]
        assert xs == sorted(xs, reverse=True)  # front to back
        gaps_m = -np.diff(xs) - CAR.length_m  # bumper to bumper
        assert gaps_m.min() >= CAR.min_gap_m
        assert all(ROAD.x_start_m + CAR.length_m <= x <= ROAD.x_end_m - CAR.length_m for x in xs)
    assert len({c.id for c in plan}) == len(plan)
    assert [c.id for c in plan] == [f"fill.{c.lane}.{n}" for n, c in enumerate(plan)]


@pytest.mark.parametrize("density", [10.0, 60.0, 120.0])
def test_no_car_starts_faster_than_it_can_follow_or_than_it_wants(density: float) -> None:
    e = ego(900.0, lane=1, speed_mps=3.0)
    plan = fill(density, seed=5, ego_pose=e)
    for lane, cars in by_lane(plan).items():
        lead_rear_m, lead_speed = math.inf, 0.0
        for c in cars:
            if lane == 1 and c.x_m < e.x_m and lead_rear_m > e.x_m:  # the first car behind the ego follows it
                lead_rear_m, lead_speed = e.x_m - e.length_m / 2, e.speed_mps
            gap_m = lead_rear_m - (c.x_m + CAR.length_m / 2) - CAR.min_gap_m
            assert c.speed_mps <= SAFE_SPEED_MARGIN * krauss_safe_speed_mps(gap_m, lead_speed, CAR) + 1e-12
            assert 0.0 <= c.speed_mps <= c.desired_mps
            assert BAND[0] <= c.desired_mps <= BAND[1]
            lead_rear_m, lead_speed = c.x_m - CAR.length_m / 2, c.speed_mps


def test_fill_keeps_clear_of_the_ego_on_every_lane() -> None:
    e = ego(1000.0)
    plan = fill(60.0, seed=1, ego_pose=e, clearance_m=25.0)
    assert all(abs(c.x_m - e.x_m) >= 25.0 for c in plan)
    free = fill(60.0, seed=1)
    assert any(abs(c.x_m - e.x_m) < 25.0 for c in free)


def test_fill_is_one_plan_per_seed() -> None:
    assert fill(30.0, seed=7) == fill(30.0, seed=7)
    assert fill(30.0, seed=7) != fill(30.0, seed=8)


# ---------------------------------------------------------------- inflow


def _run_inflow(
    inflow: Inflow, duration_s: float, dt_s: float, *, free: bool, start_s: float = 0.0
) -> list[tuple[float, str, int, float]]:
    """(time, id, lane, desired speed) of every arrival; with ``free`` each is inserted at once."""
    arrivals = []
    for k in range(round(duration_s / dt_s)):
        t = start_s + k * dt_s
        cars = inflow.due(t)
        arrivals += [(t, c.id, c.lane, c.desired_mps) for c in cars]
        if free:
            inflow.departed(c.id for c in cars)
    return arrivals


def test_inflow_comes_at_density_times_mean_speed() -> None:
    density, dt_s = 20.0, 0.05
    headway_mean_s = 1000.0 / (density * sum(BAND) / 2)  # 6.67 s at 7.5 m/s
    inflow = Inflow(2, density, BAND, np.random.default_rng(4), start_s=0.0)
    arrivals = _run_inflow(inflow, 4000.0, dt_s, free=True)
    per_lane = Counter(lane for _, _, lane, _ in arrivals)
    for lane in (0, 1):
        assert per_lane[lane] == pytest.approx(4000.0 / headway_mean_s, rel=0.05)
        times = [t for t, _, ln, _ in arrivals if ln == lane]
        headways = np.diff(times)
        assert headways.min() >= HEADWAY_SPREAD[0] * headway_mean_s - dt_s
        assert headways.max() <= HEADWAY_SPREAD[1] * headway_mean_s + dt_s
    assert all(BAND[0] <= v <= BAND[1] for *_, v in arrivals)
    assert [vid for _, vid, _, _ in arrivals] == [f"flow.{ln}.{n}" for n, (_, _, ln, _) in enumerate(arrivals)]


def test_a_blocked_entry_drops_arrivals_until_its_car_departs() -> None:
    inflow = Inflow(2, 60.0, BAND, np.random.default_rng(2), start_s=0.0)
    blocked = _run_inflow(inflow, 60.0, 0.05, free=False)
    assert sorted(lane for *_, lane, _ in blocked) == [0, 1]  # one car a lane, the rest dropped
    inflow.departed([blocked[0][1]])  # the first lane's car got in
    more = _run_inflow(inflow, 60.0, 0.05, free=False, start_s=60.0)
    assert [lane for *_, lane, _ in more] == [blocked[0][2]]


def test_inflow_is_one_sequence_per_seed() -> None:
    def run(seed: int) -> list[tuple[float, str, int, float]]:
        return _run_inflow(Inflow(2, 30.0, BAND, np.random.default_rng(seed), start_s=0.0), 300.0, 0.05, free=True)

    assert run(1) == run(1)
    assert run(1) != run(2)
