"""LaneKeeper (eq. 8) on exact image lines of a straight two-lane road, checked by hand.

Road axis: lateral position from the right lane's centre, left positive [m]; the
borders are at -W/2, W/2 (the dashed line) and 3W/2. The lines the keeper is
given are the exact pinhole images of those borders
(:func:`~ego_sim.geometry.camera.image_line_of_ground_line`), so every expected
value below follows from the geometry and eq. 8 alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ego_sim.control.lateral import LaneKeeper, error_jacobian, lane_errors, lateral_gains
from ego_sim.errors import UserError
from ego_sim.geometry.camera import Line, image_line_of_ground_line
from ego_sim.types import CameraSpec, LaneEstimate
from ego_sim.world import CarParams

SPEC = CameraSpec()
W = 3.2
L_M = CarParams().wheelbase_m
W_S, ZETA = 0.12, 0.9  # lateral_gains' defaults: spatial frequency [rad/m], damping


def seen_from(y_m: float, border_m: float, heading_rad: float = 0.0) -> Line:
    """The image line of the road border at ``border_m`` for an ego at ``y_m``, yawed ``heading_rad`` left."""
    return image_line_of_ground_line((border_m - y_m) / math.cos(heading_rad), SPEC, heading_rad=heading_rad)


def lane_seen_from(y_m: float, lane: int, heading_rad: float = 0.0) -> LaneEstimate:
    """Both borders of ``lane`` as the camera of an ego at ``y_m`` reports them."""
    centre = lane * W
    return LaneEstimate(0.0, seen_from(y_m, centre + W / 2, heading_rad), seen_from(y_m, centre - W / 2, heading_rad))


def keeper_at(y_m: float, heading_rad: float = 0.0, *, max_steer_rad: float = 0.5) -> LaneKeeper:
    """A keeper that believes it is near ``y_m`` (from earlier frames) and has seen from there its lane's borders."""
    lane = round(y_m / W)
    keeper = LaneKeeper(SPEC, W, L_M, lane=lane, max_steer_rad=max_steer_rad)
    keeper.position_m = y_m + 0.3  # an earlier belief, off by 0.3 m: the borders seen put it right
    keeper.observe(lane_seen_from(y_m, lane, heading_rad))
    return keeper


# --------------------------------------------------------------------------- gains


def test_gains_place_the_poles_the_wheelbase_asks_for() -> None:
    """``[K_rho, K_theta] J = -[l w_s^2, 2 zeta w_s l]`` with ``l`` the car's wheelbase (2.7 m)."""
    assert CarParams().wheelbase_m == pytest.approx(2.7)
    gains = np.array(lateral_gains(SPEC, W, wheelbase_m=L_M))
    k = gains @ error_jacobian(SPEC, W)
    assert k == pytest.approx([-L_M * W_S**2, -2 * ZETA * W_S * L_M], rel=1e-6)
    # Both feedback gains are proportional to l: a car twice as long steers twice as hard.
    assert np.array(lateral_gains(SPEC, W, wheelbase_m=2 * L_M)) == pytest.approx(2 * gains)


def test_gains_refuse_non_positive_parameters() -> None:
    with pytest.raises(UserError, match="must be positive"):
        lateral_gains(SPEC, W, wheelbase_m=L_M, damping=0.0)
    with pytest.raises(UserError, match="must be positive"):
        LaneKeeper(SPEC, W, 0.0)


def test_the_keeper_steers_with_the_wheelbase_gains() -> None:
    y = -0.1  # 10 cm right of the lane centre: a small, linear-range error
    short, long_ = keeper_at(y), LaneKeeper(SPEC, W, 2 * L_M)
    long_.observe(lane_seen_from(y, 0))
    delta = short.steer(0, 0.1)
    assert long_.steer(0, 0.1) == pytest.approx(2 * delta)
    # Linear design: delta = -k_y e_y = l w_s^2 * 0.1 m (2.7 * 0.0144 * 0.1 = 0.0039 rad), to first order.
    assert delta == pytest.approx(L_M * W_S**2 * 0.1, rel=0.05)


# --------------------------------------------------------------------------- eq. 8


def test_errors_and_steering_are_eq_8() -> None:
    """Each border's error is desired minus observed; eq. 8 averages them and weighs them by the gains."""
    keeper = keeper_at(0.0)
    ld, rd = seen_from(0.0, W / 2), seen_from(0.0, -W / 2)  # centred: the desired lines of lane 0
    left, right = (ld[0] - 6.0, ld[1] + 0.02), (rd[0] + 2.0, rd[1] + 0.01)
    keeper.observe(LaneEstimate(0.0, left, right))
    k_rho, k_theta = lateral_gains(SPEC, W, wheelbase_m=L_M)
    e_rho, e_theta = (6.0 - 2.0) / 2, (-0.02 - 0.01) / 2
    assert keeper.steer(0, 0.1) == pytest.approx(k_rho * e_rho + k_theta * e_theta)
    assert keeper.errors == pytest.approx((e_rho, e_theta))
    # One border seen: its own error alone.
    assert lane_errors([(left, W / 2)], 0.0, SPEC) == pytest.approx((6.0, -0.02))
    assert lane_errors([(right, -W / 2)], 0.0, SPEC) == pytest.approx((-2.0, -0.01))


def test_centred_and_aligned_means_no_error_and_no_steer() -> None:
    keeper = keeper_at(0.0)
    assert keeper.position_m == pytest.approx(0.0, abs=1e-9)
    assert keeper.steer(0, 0.1) == pytest.approx(0.0, abs=1e-9)
    assert keeper.errors == pytest.approx((0.0, 0.0), abs=1e-9)


@pytest.mark.parametrize(("y_m", "heading_rad"), [(0.5, 0.0), (0.0, 0.1), (0.3, 0.05), (0.4, -0.02)])
def test_steering_sign_and_mirror_symmetry(y_m: float, heading_rad: float) -> None:
    """Left of the centre, yawed left, or both by more than the heading corrects: steer right; the mirror, left."""
    left_of = keeper_at(y_m, heading_rad).steer(0, 0.1)
    right_of = keeper_at(-y_m, -heading_rad).steer(0, 0.1)
    assert left_of < -1e-3
    assert right_of == pytest.approx(-left_of)


def test_steering_is_clipped() -> None:
    keeper = keeper_at(1.2, max_steer_rad=0.01)
    assert keeper.steer(0, 0.1) == pytest.approx(-0.01)


def test_no_border_holds_the_last_command() -> None:
    keeper = keeper_at(-0.4)
    delta = keeper.steer(0, 0.1)
    assert delta > 0
    keeper.observe(LaneEstimate(0.1, None, None))
    assert keeper.steer(0, 0.1) == delta
    assert keeper.desired_lines() == []


@pytest.mark.parametrize("target_m", [0.2, 0.8, 1.6, 3.2])
def test_lane_change_sized_targets_keep_sign_and_symmetry(target_m: float) -> None:
    """From the middle of three lanes, a target ``target_m`` left and right: opposite steers of one size.

    Never weaker than the linear design (``l w_s^2 target``), at most about twice as strong
    (the bottom-centre line origin of geometry.camera is what keeps it so).
    """
    deltas = []
    for target_lane in (2, 0):
        keeper = LaneKeeper(SPEC, W, L_M, n_lanes=3, lane=1, max_steer_rad=10.0)
        keeper.observe(lane_seen_from(W, 1))
        deltas.append(keeper.steer(target_lane, target_m / keeper.lateral_rate_mps))
    assert deltas[0] > 0
    assert deltas[1] == pytest.approx(-deltas[0])
    assert 0.95 <= deltas[0] / (L_M * W_S**2 * target_m) <= 2.2


# --------------------------------------------------------------------------- target lane, lane switch


def test_the_target_moves_at_the_lateral_rate() -> None:
    keeper = keeper_at(0.0)
    keeper.steer(1, 1.0)  # 0.8 m/s for 1 s: the target is 0.8 m left of lane 0's centre
    assert np.array(keeper.desired_lines()) == pytest.approx(np.array([seen_from(0.8, W / 2), seen_from(0.8, -W / 2)]))
    keeper.steer(1, 10.0)  # no further than the target lane's centre
    assert np.array(keeper.desired_lines()) == pytest.approx(np.array([seen_from(W, W / 2), seen_from(W, -W / 2)]))


def test_desired_lines_for_the_target_lane() -> None:
    """Centred in lane 0 and asked for lane 1: lane 0's left border is desired where a centred car sees its right."""
    keeper = keeper_at(0.0)
    own = keeper.desired_lines()
    # Own lane, symmetric camera: mirrored lines, the left one with theta > 0.
    assert own[0] == pytest.approx((-own[1][0], -own[1][1]))
    assert own[0][1] > 0 > own[1][1]
    keeper.steer(1, W / keeper.lateral_rate_mps)
    left_d, right_d = keeper.desired_lines()
    assert left_d == pytest.approx(own[1])
    assert right_d == pytest.approx(image_line_of_ground_line(-1.5 * W, SPEC))


def test_lane_switch_on_crossing_the_dashed_line() -> None:
    """Across the dashed line the camera reports the left lane's borders; the keeper moves to lane 1."""
    keeper = keeper_at(1.4)
    assert keeper.lane == 0
    assert keeper.offset_in_lane_m == pytest.approx(1.4)
    keeper.observe(lane_seen_from(1.8, 1))  # the road's left edge and the dashed line
    assert keeper.position_m == pytest.approx(1.8)
    assert keeper.lane == 1
    assert keeper.offset_in_lane_m == pytest.approx(1.8 - W)
    # Steering on to lane 1's centre now means moving left (1.4 m to go).
    assert keeper.steer(1, 10.0) > 0
    # Straddling the line, the two borders the camera happens to report are each recognised by place.
    keeper.observe(LaneEstimate(0.0, seen_from(1.7, 1.5 * W), seen_from(1.7, -W / 2)))
    assert keeper.position_m == pytest.approx(1.7)


def test_prediction_dead_reckons_and_can_switch_lanes() -> None:
    keeper = keeper_at(1.4, heading_rad=0.1)
    assert keeper.heading_err_rad == pytest.approx(0.1)
    keeper.predict(speed_mps=10.0, dt_s=0.5)  # 10 m/s * sin(0.1) * 0.5 s = 0.499 m to the left
    assert keeper.position_m == pytest.approx(1.4 + 5.0 * math.sin(0.1))
    assert keeper.lane == 1


def test_borders_far_from_every_road_border_are_ignored() -> None:
    keeper = keeper_at(0.0)
    # A line 0.6 m left of the ego (a car's edge, say): 1.0 m from the nearest road border (1.6 m), beyond the gate.
    keeper.observe(LaneEstimate(0.0, seen_from(0.0, 0.6), None))
    assert keeper.desired_lines() == []
    assert keeper.position_m == pytest.approx(0.0, abs=1e-9)


def test_mean_of_a_few_floats_is_numpys_bit_for_bit() -> None:
    from ego_sim.control.lateral import _mean

    rng = np.random.default_rng(3)
    cases = [[-0.0], [-0.0, -0.0], [0.1, 0.2], [1e16, 1.0, -1e16]]
    cases += [list(rng.normal(0.0, 10.0 ** rng.integers(-8, 8), rng.integers(1, 8))) for _ in range(2000)]
    for values in cases:
        want = float(np.mean(values))
        assert _mean(values) == want or (np.isnan(want) and np.isnan(_mean(values)))
        assert np.signbit(_mean(values)) == np.signbit(want)
