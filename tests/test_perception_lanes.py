"""Camera lane detection, and eq. 8 lane keeping closed on it, on frames synthesised with the pinhole model.

No simulator: frames come from :func:`test_perception_synth.render_road`; the
closed loop integrates the paper's kinematic model (eqs. 4-6) around the
:class:`~ego_sim.control.lateral.LaneKeeper` the episode's step loop runs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_perception_synth import render_road

from ego_sim.control.lateral import LaneKeeper
from ego_sim.errors import UserError
from ego_sim.geometry.camera import Line, ground_line_from_image_line, image_line_of_ground_line
from ego_sim.perception import lanes
from ego_sim.types import CameraSpec, LaneEstimate
from ego_sim.world import CarParams

SPEC = CameraSpec()
W = 3.2
WHEELBASE_M = CarParams().wheelbase_m


def true_borders(offset_m: float, heading_rad: float, spec: CameraSpec = SPEC) -> tuple[Line, Line]:
    """The exact image lines of the ego lane's borders for an ego at ``offset_m`` left of centre, yawed left."""
    c = math.cos(heading_rad)
    return (
        image_line_of_ground_line((W / 2 - offset_m) / c, spec, heading_rad=heading_rad),
        image_line_of_ground_line((-W / 2 - offset_m) / c, spec, heading_rad=heading_rad),
    )


def assert_on_road(line: Line | None, y_m: float, heading_rad: float, spec: CameraSpec = SPEC) -> None:
    """``line`` back-projects to the road line ``y_m`` [m] from the ego's centre (perpendicular), at ``heading_rad``."""
    assert line is not None
    ground = ground_line_from_image_line(line, spec)
    assert ground is not None
    y_at_centre_m, psi = ground
    assert y_at_centre_m * math.cos(psi) == pytest.approx(y_m, abs=0.08)
    assert psi == pytest.approx(heading_rad, abs=0.01)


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
    assert_on_road(est.left, W / 2 - offset_m, heading_rad)
    assert_on_road(est.right, -W / 2 - offset_m, heading_rad)


def test_detect_lanes_after_crossing_reports_the_new_lane() -> None:
    # 1.8 m left of the right lane's centre: the camera is over the left lane now.
    img = render_road(SPEC, np.random.default_rng(3), ego_offset_m=1.8, dash_phase_m=4.0)
    est = lanes.detect_lanes(img, SPEC, 0.0)
    assert_on_road(est.left, 1.5 * W - 1.8, 0.0)  # the road's left edge
    assert_on_road(est.right, W / 2 - 1.8, 0.0)  # the dashed line, now on the camera's right


@pytest.mark.parametrize("gap_x_m", [6.5, 8.0, 10.0, 18.0])
def test_car_ahead_hiding_the_dashed_line_never_gives_a_wrong_border(gap_x_m: float) -> None:
    """A car close ahead hides the dashed line; the road's far edge must not stand in for it."""
    for seed in range(3):
        img = render_road(SPEC, np.random.default_rng(seed), dash_phase_m=1.0 * seed, cars_xy_m=[(gap_x_m, 0.0)])
        est = lanes.detect_lanes(img, SPEC, 0.0)
        assert_on_road(est.right, -W / 2, 0.0)
        if est.left is not None:
            assert est.left[0] == pytest.approx(true_borders(0.0, 0.0)[0][0], abs=3.0)


def test_cars_beside_do_not_disturb_the_borders() -> None:
    img = render_road(SPEC, np.random.default_rng(2), cars_xy_m=[(8.0, W), (18.0, W), (18.0, 0.0)])
    est = lanes.detect_lanes(img, SPEC, 0.0)
    assert_on_road(est.left, W / 2, 0.0)
    assert_on_road(est.right, -W / 2, 0.0)


def test_detect_lanes_on_noise_only_finds_nothing() -> None:
    rng = np.random.default_rng(7)
    img = np.clip(rng.normal(55.0, 0.05 * 255, (SPEC.height_px, SPEC.width_px, 3)), 0, 255).astype(np.uint8)
    est = lanes.detect_lanes(img, SPEC, 0.0)
    assert est.left is None
    assert est.right is None


def test_detect_lanes_rejects_wrong_image() -> None:
    with pytest.raises(UserError, match="uint8"):
        lanes.detect_lanes(np.zeros((240, 320), dtype=np.uint8), SPEC, 0.0)
    with pytest.raises(UserError, match="camera spec"):
        lanes.detect_lanes(np.zeros((100, 100, 3), dtype=np.uint8), SPEC, 0.0)


def test_detect_lanes_other_camera() -> None:
    spec = CameraSpec(width_px=640, height_px=480, fovy_deg=50.0, pitch_down_rad=0.15, z_m=1.3)
    img = render_road(spec, np.random.default_rng(0), ego_offset_m=0.3)
    est = lanes.detect_lanes(img, spec, 0.0)
    assert_on_road(est.left, W / 2 - 0.3, 0.0, spec)
    assert_on_road(est.right, -W / 2 - 0.3, 0.0, spec)


# --------------------------------------------------------------------------- eq. 8 on detected lines


@pytest.mark.parametrize(
    ("offset_m", "heading_rad", "sign"),
    [(-0.5, 0.0, 1), (0.5, 0.0, -1), (0.0, 0.1, -1), (0.0, -0.1, 1), (-0.3, -0.05, 1), (0.4, 0.05, -1)],
)
def test_steering_sign_from_real_frames(offset_m: float, heading_rad: float, sign: int) -> None:
    """Displaced right (negative offset) or yawed right: steer left (positive), and conversely."""
    img = render_road(SPEC, np.random.default_rng(11), ego_offset_m=offset_m, heading_rad=heading_rad)
    keeper = LaneKeeper(SPEC, W, WHEELBASE_M)
    keeper.observe(lanes.detect_lanes(img, SPEC, 0.0))
    assert keeper.offset_in_lane_m == pytest.approx(offset_m, abs=0.08)
    assert keeper.heading_err_rad == pytest.approx(heading_rad, abs=0.01)
    delta = keeper.steer(0, 0.1)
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
    """Close the loop of :class:`LaneKeeper` on the paper's kinematic model (eqs. 4-6), camera at 10 Hz.

    Road: lanes 0 (centre y = 0) and 1 (y = W). With ``rng`` every frame is rendered with
    the paper's noise and goes through :func:`lanes.detect_lanes`; without, the exact
    image lines of the borders are used. The keeper is called as the episode's step
    loop calls it: ``predict`` every step, ``observe`` and ``steer`` at every frame.
    ``ys`` collects y at every frame. Returns the final (y, heading, max |steer|).
    """
    road_y = [-W / 2, W / 2, 1.5 * W]
    x, y, psi, delta = 0.0, y0_m, psi0_rad, 0.0
    dt, cam_dt, t_cam = 0.01, 0.1, 0.0
    keeper = LaneKeeper(SPEC, W, WHEELBASE_M, n_lanes=2, lane=0 if y0_m < W / 2 else 1)
    max_delta = 0.0
    t = 0.0
    while x < distance_m:
        keeper.predict(speed_mps, dt)
        if t >= t_cam - 1e-9:
            t_cam += cam_dt
            if rng is None:
                seen = [image_line_of_ground_line((yl - y) / math.cos(psi), SPEC, heading_rad=psi) for yl in road_y]
                est = LaneEstimate(t, *lanes.select_ego_lane(seen, SPEC))
            else:
                lane_now = 0 if y < W / 2 else 1
                img = render_road(
                    SPEC, rng, ego_offset_m=y - lane_now * W, heading_rad=psi, ego_lane=lane_now, dash_phase_m=x % 9.0
                )
                est = lanes.detect_lanes(img, SPEC, t)
            if ys is not None:
                ys.append(y)
            keeper.observe(est)
            delta = keeper.steer(target_lane, cam_dt)
            max_delta = max(max_delta, abs(delta))
        x += speed_mps * math.cos(psi + delta) * dt
        y += speed_mps * math.sin(psi + delta) * dt
        psi += speed_mps / WHEELBASE_M * math.sin(delta) * dt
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
