"""Camera lane perception and eq. 8 steering, on frames synthesised with the pinhole model (no simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_perception_synth import render_road

from ego_sim.errors import UserError
from ego_sim.perception import lanes
from ego_sim.types import CameraSpec, LaneEstimate

SPEC = CameraSpec()
W = 3.2


def true_borders(offset_m: float, heading_rad: float, spec: CameraSpec = SPEC) -> tuple[lanes.Line, lanes.Line]:
    """The exact image lines of the ego lane's borders for an ego at ``offset_m`` left of centre, yawed left."""
    c = math.cos(heading_rad)
    return (
        lanes.image_line_of_ground_line((W / 2 - offset_m) / c, spec, heading_rad=heading_rad),
        lanes.image_line_of_ground_line((-W / 2 - offset_m) / c, spec, heading_rad=heading_rad),
    )


# --------------------------------------------------------------------------- geometry


def test_intrinsics_match_the_pinhole_spec() -> None:
    f_px, cu, cv = lanes.intrinsics(SPEC)
    assert f_px == pytest.approx(120.0 / math.tan(math.radians(30.0)))
    assert (cu, cv) == (159.5, 119.5)
    assert lanes.horizon_row(SPEC) == pytest.approx(119.5 - f_px * math.tan(0.2))


def test_project_ground_points_hand_worked() -> None:
    f_px, cu, cv = lanes.intrinsics(SPEC)
    d = 10.0  # a road point 10 m ahead of the ego centre, on its axis
    depression = math.atan2(SPEC.z_m, d - SPEC.x_m)
    uv = lanes.project_ground_points(np.array([[d, 0.0], [d, 1.0]]), SPEC)
    assert uv[0, 0] == pytest.approx(cu)
    assert uv[0, 1] == pytest.approx(cv + f_px * math.tan(depression - SPEC.pitch_down_rad))
    assert uv[1, 0] < cu  # left of the axis projects left of the centre column
    # A point at camera height far ahead lands on the horizon row; one behind the camera is NaN.
    far = lanes.project_ground_points(np.array([[1e6, 0.0, SPEC.z_m], [-5.0, 0.0, 0.0]]), SPEC)
    assert far[0, 1] == pytest.approx(lanes.horizon_row(SPEC), abs=1e-3)
    assert np.isnan(far[1]).all()


def test_project_ground_points_rejects_bad_shape() -> None:
    with pytest.raises(UserError, match="points must be"):
        lanes.project_ground_points(np.zeros((3, 4)), SPEC)


@pytest.mark.parametrize("y_m", [-4.8, -1.6, -0.2, 0.3, 1.6, 4.8])
@pytest.mark.parametrize("heading_rad", [-0.12, 0.0, 0.08])
def test_image_line_contains_the_projected_road_line(y_m: float, heading_rad: float) -> None:
    rho, theta = lanes.image_line_of_ground_line(y_m, SPEC, heading_rad=heading_rad)
    assert -math.pi / 2 < theta <= math.pi / 2
    s = np.linspace(3.0, 60.0, 7)
    pts = np.column_stack([s * math.cos(-heading_rad), y_m + s * math.sin(-heading_rad)])
    uv = lanes.project_ground_points(pts, SPEC)
    u0, v0 = lanes.line_origin(SPEC)
    resid = (uv[:, 0] - u0) * math.cos(theta) + (uv[:, 1] - v0) * math.sin(theta) - rho
    np.testing.assert_allclose(resid, 0.0, atol=1e-6)
    assert lanes.ground_line_from_image_line((rho, theta), SPEC) == pytest.approx((y_m, heading_rad), abs=1e-6)


def test_opencv_conversion_round_trips() -> None:
    for line in [(-120.5, 0.84), (120.5, -0.84), (3.0, 0.0), (-40.0, 1.2)]:
        back = lanes.from_opencv(*lanes.to_opencv(line, SPEC), SPEC)
        assert back == pytest.approx(line)


def test_desired_lines_are_the_projected_lane_borders() -> None:
    left, right = lanes.desired_lines(SPEC, W)
    assert left == pytest.approx(lanes.image_line_of_ground_line(W / 2, SPEC))
    assert right == pytest.approx(lanes.image_line_of_ground_line(-W / 2, SPEC))
    # Symmetric camera: mirrored lines; left border has theta > 0.
    assert left[0] == pytest.approx(-right[0])
    assert left[1] == pytest.approx(-right[1])
    assert left[1] > 0 > right[1]
    # Offset +W (centred in the lane on the left): the seen lane's left border would be
    # right under a centred car's right border, its right border one lane further right.
    l2, r2 = lanes.desired_lines(SPEC, W, lateral_offset_m=W)
    assert l2 == pytest.approx(right)
    assert r2 == pytest.approx(lanes.image_line_of_ground_line(-1.5 * W, SPEC))
    with pytest.raises(UserError):
        lanes.desired_lines(SPEC, 0.0)


# --------------------------------------------------------------------------- detection

CASES = [
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 4.0),
    (0.5, 0.0, 2.0),
    (-0.5, 0.0, 7.0),
    (0.0, 0.1, 1.0),
    (0.0, -0.1, 5.0),
    (0.8, 0.05, 3.0),
    (-0.3, -0.15, 2.0),
    (1.2, 0.0, 0.0),
]


@pytest.mark.parametrize(("offset_m", "heading_rad", "phase_m"), CASES)
@pytest.mark.parametrize("seed", [0, 1])
def test_detect_lanes_under_paper_noise(offset_m: float, heading_rad: float, phase_m: float, seed: int) -> None:
    img = render_road(
        SPEC, np.random.default_rng(seed), ego_offset_m=offset_m, heading_rad=heading_rad, dash_phase_m=phase_m
    )
    est = lanes.detect_lanes(img, SPEC, time_s=1.5)
    assert est.time_s == 1.5
    assert est.left is not None
    assert est.right is not None
    for got, want in zip((est.left, est.right), true_borders(offset_m, heading_rad), strict=True):
        assert got[0] == pytest.approx(want[0], abs=3.0)  # rho [px]
        assert got[1] == pytest.approx(want[1], abs=0.02)  # theta [rad]
    assert lanes.lateral_offset_from_lines(est, SPEC, W) == pytest.approx(offset_m, abs=0.08)
    assert lanes.heading_error_from_lines(est, SPEC) == pytest.approx(heading_rad, abs=0.01)


def test_detect_lanes_after_crossing_reports_the_new_lane() -> None:
    # 1.8 m left of the right lane's centre: the camera is over the left lane now.
    img = render_road(SPEC, np.random.default_rng(3), ego_offset_m=1.8, dash_phase_m=4.0)
    est = lanes.detect_lanes(img, SPEC, 0.0)
    assert lanes.lateral_offset_from_lines(est, SPEC, W) == pytest.approx(1.8 - W, abs=0.08)
    assert lanes.lane_switch(1.4, lanes.lateral_offset_from_lines(est, SPEC, W), W) == 1


@pytest.mark.parametrize("gap_x_m", [6.5, 8.0, 10.0, 18.0])
def test_car_ahead_hiding_the_dashed_line_never_gives_a_wrong_border(gap_x_m: float) -> None:
    """A car close ahead hides the dashed line; the road's far edge must not stand in for it."""
    for seed in range(3):
        img = render_road(SPEC, np.random.default_rng(seed), dash_phase_m=1.0 * seed, cars_xy_m=[(gap_x_m, 0.0)])
        est = lanes.detect_lanes(img, SPEC, 0.0)
        assert est.right is not None
        assert lanes.lateral_offset_from_lines(est, SPEC, W) == pytest.approx(0.0, abs=0.08)
        if est.left is not None:
            assert est.left[0] == pytest.approx(true_borders(0.0, 0.0)[0][0], abs=3.0)


def test_cars_beside_do_not_disturb_the_borders() -> None:
    img = render_road(SPEC, np.random.default_rng(2), cars_xy_m=[(8.0, W), (18.0, W), (18.0, 0.0)])
    est = lanes.detect_lanes(img, SPEC, 0.0)
    assert lanes.lateral_offset_from_lines(est, SPEC, W) == pytest.approx(0.0, abs=0.08)
    assert lanes.heading_error_from_lines(est, SPEC) == pytest.approx(0.0, abs=0.01)


def test_detect_lanes_on_noise_only_finds_nothing() -> None:
    rng = np.random.default_rng(7)
    img = np.clip(rng.normal(55.0, 0.05 * 255, (SPEC.height_px, SPEC.width_px, 3)), 0, 255).astype(np.uint8)
    est = lanes.detect_lanes(img, SPEC, 0.0)
    assert est.left is None
    assert est.right is None
    assert lanes.steering(est, lanes.desired_lines(SPEC, W), 0.01, 0.3) == 0.0
    assert lanes.lateral_offset_from_lines(est, SPEC, W) is None


def test_detect_lanes_rejects_wrong_image() -> None:
    with pytest.raises(UserError, match="uint8"):
        lanes.detect_lanes(np.zeros((240, 320), dtype=np.uint8), SPEC, 0.0)
    with pytest.raises(UserError, match="camera spec"):
        lanes.detect_lanes(np.zeros((100, 100, 3), dtype=np.uint8), SPEC, 0.0)


def test_detect_lanes_other_camera() -> None:
    spec = CameraSpec(width_px=640, height_px=480, fovy_deg=50.0, pitch_down_rad=0.15, z_m=1.3)
    img = render_road(spec, np.random.default_rng(0), ego_offset_m=0.3)
    est = lanes.detect_lanes(img, spec, 0.0)
    assert lanes.lateral_offset_from_lines(est, spec, W) == pytest.approx(0.3, abs=0.08)


# --------------------------------------------------------------------------- eq. 8


def test_steering_is_eq_8() -> None:
    desired = ((-120.0, 0.8), (120.0, -0.8))
    est = LaneEstimate(0.0, (-110.0, 0.75), (125.0, -0.9))
    e_rho = (-120.0 + 110.0 + 120.0 - 125.0) / 2
    e_theta = (0.8 - 0.75 - 0.8 + 0.9) / 2
    assert lanes.lane_errors(est, desired) == pytest.approx((e_rho, e_theta))
    assert lanes.steering(est, desired, 0.004, 0.3) == pytest.approx(0.004 * e_rho + 0.3 * e_theta)
    # One border: its own error alone.
    only_left = LaneEstimate(0.0, (-110.0, 0.75), None)
    assert lanes.steering(only_left, desired, 0.004, 0.3) == pytest.approx(0.004 * -10.0 + 0.3 * 0.05)
    only_right = LaneEstimate(0.0, None, (125.0, -0.9))
    assert lanes.steering(only_right, desired, 0.004, 0.3) == pytest.approx(0.004 * -5.0 + 0.3 * 0.1)
    # Clipped.
    assert lanes.steering(est, desired, 10.0, 0.0, max_steer_rad=0.4) == pytest.approx(-0.4)


def test_gains_invert_the_geometry() -> None:
    k_rho, k_theta = lanes.lateral_gains(SPEC, W, spatial_freq_radpm=0.12, damping=0.9)
    j = lanes.error_jacobian(SPEC, W)
    # delta = K J (e_y, psi) must equal -(l w^2) e_y - (2 zeta w l) psi.
    k = np.array([k_rho, k_theta]) @ j
    assert k == pytest.approx([-2.7 * 0.12**2, -2 * 0.9 * 0.12 * 2.7], rel=1e-6)
    with pytest.raises(UserError):
        lanes.lateral_gains(SPEC, W, damping=0.0)


@pytest.mark.parametrize(
    ("offset_m", "heading_rad", "sign"),
    [(-0.5, 0.0, 1), (0.5, 0.0, -1), (0.0, 0.1, -1), (0.0, -0.1, 1), (-0.3, -0.05, 1), (0.4, 0.05, -1)],
)
def test_steering_sign_from_real_frames(offset_m: float, heading_rad: float, sign: int) -> None:
    """Displaced right (negative offset) or yawed right: steer left (positive), and conversely."""
    img = render_road(SPEC, np.random.default_rng(11), ego_offset_m=offset_m, heading_rad=heading_rad)
    est = lanes.detect_lanes(img, SPEC, 0.0)
    delta = lanes.steering(est, lanes.desired_lines(SPEC, W), *lanes.lateral_gains(SPEC, W))
    assert np.sign(delta) == sign
    assert abs(delta) > 0.005


def _drive(
    speed_mps: float,
    y0_m: float,
    psi0_rad: float,
    distance_m: float,
    target_lane: int = 0,
    rng: np.random.Generator | None = None,
    ys: list[float] | None = None,
) -> tuple[float, float, float]:
    """Close the loop on the paper's kinematic model (eqs. 4-6) with the camera at 10 Hz.

    Road: lanes 0 (centre y = 0) and 1 (y = W). With ``rng`` every frame is rendered with
    the paper's noise and goes through :func:`lanes.detect_lanes`; without, the exact
    image lines of the borders are used. ``ys`` collects y at every frame.
    Returns the final (y, heading, max |steer|).
    """
    gains = lanes.lateral_gains(SPEC, W)
    road_y = [-W / 2, W / 2, 1.5 * W]
    x, y, psi, delta = 0.0, y0_m, psi0_rad, 0.0
    dt, cam_dt, t_cam = 0.01, 0.1, 0.0
    offset_target = None
    prev_off: float | None = None
    max_delta = 0.0
    t = 0.0
    while x < distance_m:
        if t >= t_cam - 1e-9:
            t_cam += cam_dt
            if rng is None:
                seen = [
                    lanes.image_line_of_ground_line((yl - y) / math.cos(psi), SPEC, heading_rad=psi) for yl in road_y
                ]
                est = LaneEstimate(t, *lanes.select_ego_lane(seen, SPEC))
            else:
                lane_now = 0 if y < W / 2 else 1
                img = render_road(
                    SPEC, rng, ego_offset_m=y - lane_now * W, heading_rad=psi, ego_lane=lane_now, dash_phase_m=x % 9.0
                )
                est = lanes.detect_lanes(img, SPEC, t)
            if ys is not None:
                ys.append(y)
            off = lanes.lateral_offset_from_lines(est, SPEC, W)
            if offset_target is None:
                lane_now = 0 if y < W / 2 else 1
                offset_target = (target_lane - lane_now) * W
            offset_target -= lanes.lane_switch(prev_off, off, W) * W
            prev_off = off
            delta = lanes.steering(est, lanes.desired_lines(SPEC, W, offset_target), *gains)
            max_delta = max(max_delta, abs(delta))
        x += speed_mps * math.cos(psi + delta) * dt
        y += speed_mps * math.sin(psi + delta) * dt
        psi += speed_mps / lanes.WHEELBASE_M * math.sin(delta) * dt
        t += dt
    return y, psi, max_delta


@pytest.mark.parametrize("speed_mps", [4.0, 11.0])
def test_lane_keeping_converges_at_both_speeds(speed_mps: float) -> None:
    y, psi, _ = _drive(speed_mps, y0_m=-0.6, psi0_rad=0.05, distance_m=80.0)
    assert abs(y) < 0.05
    assert abs(psi) < 0.01


@pytest.mark.parametrize("speed_mps", [4.0, 11.0])
def test_lane_change_through_the_same_law_ends_centred(speed_mps: float) -> None:
    y, psi, max_delta = _drive(speed_mps, y0_m=0.0, psi0_rad=0.0, distance_m=90.0, target_lane=1)
    assert y == pytest.approx(W, abs=0.05)
    assert abs(psi) < 0.01
    assert max_delta < 0.3
    back, _, _ = _drive(speed_mps, y0_m=W, psi0_rad=0.0, distance_m=90.0, target_lane=0)
    assert back == pytest.approx(0.0, abs=0.05)


def test_lane_switch_counts_lanes() -> None:
    assert lanes.lane_switch(1.5, -1.6, W) == 1
    assert lanes.lane_switch(-1.5, 1.6, W) == -1
    assert lanes.lane_switch(0.2, 0.25, W) == 0
    assert lanes.lane_switch(None, 0.25, W) == 0


@pytest.mark.slow
@pytest.mark.parametrize("speed_mps", [4.0, 11.0])
def test_closed_loop_on_noisy_frames_keeps_and_changes_lanes(speed_mps: float) -> None:
    """The whole camera pipeline in the loop: keeping (RMS offset < 0.15 m), then a lane change to the left."""
    ys: list[float] = []
    y, _, _ = _drive(speed_mps, y0_m=0.3, psi0_rad=0.0, distance_m=60.0, rng=np.random.default_rng(1), ys=ys)
    settled = np.array(ys[len(ys) // 2 :])
    assert math.sqrt(float(np.mean(settled**2))) < 0.15
    y, psi, _ = _drive(speed_mps, y0_m=0.0, psi0_rad=0.0, distance_m=70.0, target_lane=1, rng=np.random.default_rng(2))
    assert y == pytest.approx(W, abs=0.1)
    assert abs(psi) < 0.02


@pytest.mark.parametrize("target_m", [-3.2, -1.6, -0.8, -0.2, 0.2, 0.8, 1.6, 3.2])
def test_eq8_keeps_its_sign_and_symmetry_for_lane_change_sized_errors(target_m: float) -> None:
    gains = lanes.lateral_gains(SPEC, W)
    centred = LaneEstimate(0.0, *true_borders(0.0, 0.0))
    delta = lanes.steering(centred, lanes.desired_lines(SPEC, W, target_m), *gains, max_steer_rad=10.0)
    mirrored = lanes.steering(centred, lanes.desired_lines(SPEC, W, -target_m), *gains, max_steer_rad=10.0)
    assert np.sign(delta) == np.sign(target_m)
    assert delta == pytest.approx(-mirrored)
    # Never weaker than the linear design, at most about twice as strong.
    linear = 2.7 * 0.12**2 * target_m
    assert 0.95 <= delta / linear <= 2.2
