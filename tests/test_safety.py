"""Our own safety figures, hand-worked: crash kind from the footprints, footprint TTC, braking and jerk."""

from __future__ import annotations

import math

import pytest

from ego_sim.safety import HARD_BRAKE_MPS2, MotionMeter, crash_kind, footprint_ttc
from ego_sim.types import EgoPose, VehicleState

L_M, W_M = 4.5, 1.8
LANE0_Y_M, LANE1_Y_M = -4.8, -1.6  # the road's lane centres, 3.2 m apart


def ego(x_m: float = 0.0, y_m: float = LANE0_Y_M, heading_rad: float = 0.0, speed_mps: float = 10.0) -> EgoPose:
    return EgoPose(x_m, y_m, heading_rad, speed_mps, 0.0, L_M, W_M)


def car(x_m: float, y_m: float = LANE0_Y_M, speed_mps: float = 5.0, heading_rad: float = 0.0) -> VehicleState:
    lane = 0 if y_m < -3.2 else 1
    return VehicleState("c", x_m, y_m, heading_rad, speed_mps, L_M, W_M, lane)


# ---------------------------------------------------------------- crash kind at contact


@pytest.mark.parametrize("offset_m", [0.0, 0.9, -0.9, 1.5])
def test_a_straight_rear_end_is_rear_even_with_a_lateral_offset(offset_m: float) -> None:
    # The ego's front 0.1 m into the back of a car ahead: across 0.9 m the old contact-point rule said "side".
    other = car(L_M - 0.1, LANE0_Y_M + offset_m)
    assert crash_kind(ego(), other) == "rear"


@pytest.mark.parametrize("offset_m", [0.0, 0.9, -1.2])
def test_a_car_running_into_the_egos_back_is_rear_struck(offset_m: float) -> None:
    other = car(-(L_M - 0.15), LANE0_Y_M + offset_m, speed_mps=15.0)
    assert crash_kind(ego(), other) == "rear_struck"


@pytest.mark.parametrize("along_m", [0.0, 2.0, -2.0, 3.5])
def test_a_car_beside_touching_the_flank_is_a_side_swipe(along_m: float) -> None:
    # The cars overlap along the road by at least 1 m and touch across by 0.05 m.
    other = car(along_m, LANE0_Y_M + W_M - 0.05)
    assert crash_kind(ego(), other) == "side"


def test_a_lane_changing_ego_swiping_a_car_beside_is_side() -> None:
    # Ego 6 degrees into its left turn, its left flank 0.05 m into a car half a length ahead in the next lane.
    h = math.radians(6.0)
    e = ego(y_m=-3.4, heading_rad=h)
    # The ego's footprint half-extent across the road at 6 deg, plus the other's half width.
    reach = L_M / 2 * math.sin(h) + W_M / 2 * math.cos(h) + W_M / 2
    other = car(1.0, -3.4 + reach - 0.05)
    assert crash_kind(e, other) == "side"


def test_a_lane_changing_ego_running_into_the_back_of_a_car_is_rear() -> None:
    h = math.radians(6.0)
    e = ego(y_m=-3.4, heading_rad=h)
    # The other ahead, half a width to the left, its back 0.1 m over the ego's front.
    reach = L_M / 2 * math.cos(h) + W_M / 2 * math.sin(h) + L_M / 2
    other = car(reach - 0.1, -3.4 + 0.9)
    assert crash_kind(e, other) == "rear"


# ---------------------------------------------------------------- footprint time to collision


def test_ttc_to_a_slower_car_ahead_in_the_lane_is_gap_over_closing_speed() -> None:
    # 20 m bumper to bumper, closing at 10 - 5 m/s: 4 s.
    assert footprint_ttc(ego(), [car(20.0 + L_M)]) == pytest.approx(4.0)


def test_ttc_ignores_a_car_beside_and_one_pulling_away() -> None:
    assert footprint_ttc(ego(), [car(10.0, LANE1_Y_M), car(20.0, speed_mps=12.0)]) == math.inf


def test_ttc_counts_a_faster_car_closing_from_behind() -> None:
    # 10 m behind, 15 against 10 m/s: 2 s.
    assert footprint_ttc(ego(), [car(-(10.0 + L_M), speed_mps=15.0)]) == pytest.approx(2.0)


def test_ttc_during_a_lane_change_sees_both_lanes() -> None:
    # Halfway across (centre on the lane line, heading 5 deg): the car ahead in the target lane counts,
    # and so does the one ahead in the lane it leaves; the nearer in time wins.
    h = math.radians(5.0)
    e = ego(y_m=-3.2, heading_rad=h)
    e_half_x = L_M / 2 * math.cos(h) + W_M / 2 * math.sin(h)
    ahead_left = car(e_half_x + L_M / 2 + 8.0, LANE1_Y_M, speed_mps=6.0)
    ahead_right = car(e_half_x + L_M / 2 + 30.0, LANE0_Y_M, speed_mps=5.0)
    vx = 10.0 * math.cos(h)
    assert footprint_ttc(e, [ahead_right]) == pytest.approx(30.0 / (vx - 5.0))
    assert footprint_ttc(e, [ahead_left, ahead_right]) == pytest.approx(8.0 / (vx - 6.0))
    # The old rule, the lane under the ego's centre only, would have missed one of the two.
    assert footprint_ttc(ego(), [ahead_left]) == math.inf


def test_ttc_is_zero_when_touching() -> None:
    assert footprint_ttc(ego(), [car(L_M - 0.01)]) == 0.0


# ---------------------------------------------------------------- braking and jerk


def test_motion_meter_counts_hard_brake_events_and_finds_the_extremes() -> None:
    dt = 0.05
    meter = MotionMeter(0.0, 10.0)
    t, v = 0.0, 10.0
    # 0.5 s at -5 m/s^2, 0.5 s steady, 0.25 s at -6 m/s^2, then -3 m/s^2 (not hard).
    for decel, steps in ((5.0, 10), (0.0, 10), (6.0, 5), (3.0, 10)):
        for _ in range(steps):
            t, v = t + dt, v - decel * dt
            meter.step(t, v)
    assert meter.hard_brakes == 2
    assert meter.max_decel_mps2 == pytest.approx(6.0)
    # The largest jump in acceleration: 0 -> -6 m/s^2 within one step.
    assert meter.max_jerk_mps3 == pytest.approx(6.0 / dt)
    assert HARD_BRAKE_MPS2 == 4.0
