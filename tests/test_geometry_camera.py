"""The camera model of ego_sim.geometry.camera: pinhole projection and image <-> road lines, by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ego_sim.errors import UserError
from ego_sim.geometry import camera
from ego_sim.types import CameraSpec

SPEC = CameraSpec()


def test_intrinsics_match_the_pinhole_spec() -> None:
    f_px, cu, cv = camera.intrinsics(SPEC)
    assert f_px == pytest.approx(120.0 / math.tan(math.radians(30.0)))
    assert (cu, cv) == (159.5, 119.5)
    assert camera.horizon_row(SPEC) == pytest.approx(119.5 - f_px * math.tan(0.2))


def test_project_ground_points_hand_worked() -> None:
    f_px, cu, cv = camera.intrinsics(SPEC)
    d = 10.0  # a road point 10 m ahead of the ego centre, on its axis
    depression = math.atan2(SPEC.z_m, d - SPEC.x_m)
    uv = camera.project_ground_points(np.array([[d, 0.0], [d, 1.0]]), SPEC)
    assert uv[0, 0] == pytest.approx(cu)
    assert uv[0, 1] == pytest.approx(cv + f_px * math.tan(depression - SPEC.pitch_down_rad))
    assert uv[1, 0] < cu  # left of the axis projects left of the centre column
    # A point at camera height far ahead lands on the horizon row; one behind the camera is NaN.
    far = camera.project_ground_points(np.array([[1e6, 0.0, SPEC.z_m], [-5.0, 0.0, 0.0]]), SPEC)
    assert far[0, 1] == pytest.approx(camera.horizon_row(SPEC), abs=1e-3)
    assert np.isnan(far[1]).all()


def test_project_ground_points_rejects_bad_shape() -> None:
    with pytest.raises(UserError, match="points must be"):
        camera.project_ground_points(np.zeros((3, 4)), SPEC)


@pytest.mark.parametrize("y_m", [-4.8, -1.6, -0.2, 0.3, 1.6, 4.8])
@pytest.mark.parametrize("heading_rad", [-0.12, 0.0, 0.08])
def test_image_line_contains_the_projected_road_line(y_m: float, heading_rad: float) -> None:
    rho, theta = camera.image_line_of_ground_line(y_m, SPEC, heading_rad=heading_rad)
    assert -math.pi / 2 < theta <= math.pi / 2
    s = np.linspace(3.0, 60.0, 7)
    pts = np.column_stack([s * math.cos(-heading_rad), y_m + s * math.sin(-heading_rad)])
    uv = camera.project_ground_points(pts, SPEC)
    u0, v0 = camera.line_origin(SPEC)
    resid = (uv[:, 0] - u0) * math.cos(theta) + (uv[:, 1] - v0) * math.sin(theta) - rho
    np.testing.assert_allclose(resid, 0.0, atol=1e-6)
    assert camera.ground_line_from_image_line((rho, theta), SPEC) == pytest.approx((y_m, heading_rad), abs=1e-6)


def test_opencv_conversion_round_trips() -> None:
    for line in [(-120.5, 0.84), (120.5, -0.84), (3.0, 0.0), (-40.0, 1.2)]:
        back = camera.from_opencv(*camera.to_opencv(line, SPEC), SPEC)
        assert back == pytest.approx(line)


def _ground_line_by_rays(line: camera.Line, spec: CameraSpec) -> tuple[float, float] | None:
    """Back-projection from the module's building blocks, one step at a time (what Pinhole folds together)."""
    vh = camera.horizon_row(spec)
    v_lo = float(spec.height_px - 1)
    v_hi = vh + 0.35 * (v_lo - vh)
    if v_hi >= v_lo:
        return None
    p1 = camera.ray_to_ground(camera.u_at_row(line, v_lo, spec), v_lo, spec)
    p2 = camera.ray_to_ground(camera.u_at_row(line, v_hi, spec), v_hi, spec)
    if p1 is None or p2 is None or not all(math.isfinite(c) for c in (*p1, *p2)):
        return None
    dx, dy = p2[0] - p1[0], p2[1] - p1[1]
    if abs(dx) < 1e-9:
        return None
    slope = dy / dx
    return p1[1] - slope * p1[0], -math.atan(slope)


@pytest.mark.parametrize(
    "spec", [SPEC, CameraSpec(width_px=160, height_px=120, fovy_deg=45.0, x_m=0.3, z_m=1.2, pitch_down_rad=0.05)]
)
def test_pinhole_back_projection_is_the_rays_bit_for_bit(spec: CameraSpec) -> None:
    rng = np.random.default_rng(0)
    ys, headings = rng.uniform(-6.0, 6.0, 200), rng.uniform(-0.6, 0.6, 200)
    lines = [camera.image_line_of_ground_line(y, spec, heading_rad=h) for y, h in zip(ys, headings, strict=True)]
    rhos, thetas = rng.uniform(-300.0, 300.0, 200), rng.uniform(-1.5, 1.5, 200)
    lines += [(float(rho), float(theta)) for rho, theta in zip(rhos, thetas, strict=True)]
    lines += [(10.0, 0.0), (10.0, math.pi / 2)]  # vertical, and horizontal (no crossing)
    cam = camera.pinhole(spec)
    for line in lines:
        assert cam.ground_line(line) == _ground_line_by_rays(line, spec)
        assert camera.ground_line_from_image_line(line, spec) == cam.ground_line(line)


def test_pinhole_of_a_camera_looking_up_sees_no_road() -> None:
    up = CameraSpec(pitch_down_rad=-0.6)  # the horizon below the bottom row: no row sees the road
    assert camera.ground_line_from_image_line((0.0, 0.3), up) is None
