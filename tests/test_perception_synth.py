"""Synthetic sensor data for the perception tests: no simulator, numpy and OpenCV only.

* :func:`render_road`: a camera frame of the two-lane road (dark asphalt, solid white
  outer lines, a dashed white centre line) drawn with the pinhole model of
  ``ego_sim.geometry.camera.project_ground_points``, plus the paper's 5% noise.
* :func:`lidar_scan`: an analytic ray cast of a spinning lidar (``LidarSpec``) against
  axis-aligned boxes (other cars), the road plane and the ego's own chassis, with
  Gaussian range noise.
"""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from ego_sim.geometry.camera import project_ground_points
from ego_sim.types import CameraSpec, FloatArray, LidarSpec

ASPHALT_RGB = (55, 55, 58)
PAINT_RGB = (235, 235, 235)
SKY_RGB = (150, 175, 210)
STRIPE_WIDTH_M = 0.15
DASH_M, GAP_M = 3.0, 6.0
CAR_L_M, CAR_W_M, CAR_H_M = 4.5, 1.8, 1.5
EGO_L_M, EGO_W_M, EGO_H_M = 4.5, 1.8, 1.4


def _lane_to_ego(xy_lane: FloatArray, ego_offset_m: float, heading_rad: float) -> FloatArray:
    """Lane-frame (x along the road from the ego, y left of the ego lane's centre) to ego frame."""
    d = xy_lane - np.array([0.0, ego_offset_m])
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def road_lines_y(lane_width_m: float, ego_lane: int = 0, n_lanes: int = 2) -> list[tuple[float, bool]]:
    """Lane-frame y of every painted line (relative to the ego lane's centre) and whether it is dashed."""
    right_edge = -lane_width_m / 2 - ego_lane * lane_width_m
    return [(right_edge + k * lane_width_m, 0 < k < n_lanes) for k in range(n_lanes + 1)]


def render_road(
    spec: CameraSpec,
    rng: np.random.Generator | None,
    *,
    lane_width_m: float = 3.2,
    ego_offset_m: float = 0.0,
    heading_rad: float = 0.0,
    ego_lane: int = 0,
    dash_phase_m: float = 0.0,
    noise_std_frac: float = 0.05,
    cars_xy_m: npt.ArrayLike = (),
    car_rgb: tuple[int, int, int] = (40, 70, 200),
) -> npt.NDArray[np.uint8]:
    """An RGB frame seen by an ego at ``ego_offset_m`` left of its lane centre, yawed ``heading_rad`` left.

    ``cars_xy_m``: centres of other cars in the lane frame (x ahead of the ego, y from the
    ego lane's centre) [m], drawn as boxes aligned with the road, nearest last.
    """
    h, w = spec.height_px, spec.width_px
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = ASPHALT_RGB
    # Sky above the horizon of a flat infinite road.
    f_px = (h / 2) / math.tan(math.radians(spec.fovy_deg) / 2)
    vh = (h - 1) / 2 - f_px * math.tan(spec.pitch_down_rad)
    img[: max(0, math.floor(vh) + 1)] = SKY_RGB
    x_far = 120.0
    quads = []  # every painted stripe, cut into quads (x0, x1, y_line) along the road
    for y_line, dashed in road_lines_y(lane_width_m, ego_lane):
        if dashed:
            starts = np.arange(-dash_phase_m - 9.0, x_far, DASH_M + GAP_M)
            pieces = [(a, a + DASH_M) for a in starts]
        else:
            pieces = [(-10.0, x_far)]
        for a, b in pieces:
            # Subdivide so every drawn quad lies in front of the camera.
            xs = np.linspace(a, b, max(2, int((b - a) / 0.5) + 1))
            quads.extend((x0, x1, y_line) for x0, x1 in itertools.pairwise(xs))
    # All quads' corners at once (numpy's per-call cost, not the drawing, is what a frame costs).
    x0, x1, yc = np.array(quads).T
    lo, hi = yc - STRIPE_WIDTH_M / 2, yc + STRIPE_WIDTH_M / 2
    corners = np.stack([np.column_stack(c) for c in ((x0, lo), (x1, lo), (x1, hi), (x0, hi))], axis=1)
    ego = _lane_to_ego(corners.reshape(-1, 2), ego_offset_m, heading_rad).reshape(-1, 4, 2)
    ego = ego[np.all(ego[:, :, 0] >= spec.x_m + 0.3, axis=1)]
    uv = project_ground_points(ego.reshape(-1, 2), spec).reshape(-1, 4, 2)
    # OpenCV's fillPoly puts integer coordinates at pixel centres, as project_ground_points does.
    for quad_px in np.round(uv * 16).astype(np.int32):
        cv2.fillPoly(img, [quad_px], PAINT_RGB, lineType=cv2.LINE_AA, shift=4)
    cars = np.asarray(cars_xy_m, dtype=float).reshape(-1, 2)
    for cx, cy in sorted(cars.tolist(), key=lambda c: -c[0]):
        corners = np.array(
            [[cx + sx * CAR_L_M / 2, cy + sy * CAR_W_M / 2] for sx in (-1, 1) for sy in (-1, 1)], dtype=float
        )
        ego_xy = _lane_to_ego(corners, ego_offset_m, heading_rad)
        if np.any(ego_xy[:, 0] < spec.x_m + 0.3):
            continue
        pts3 = np.vstack([np.column_stack([ego_xy, np.full(4, z)]) for z in (0.0, CAR_H_M)])
        hull = cv2.convexHull(np.round(project_ground_points(pts3, spec) * 16).astype(np.int32))
        cv2.fillPoly(img, [hull], car_rgb, lineType=cv2.LINE_AA, shift=4)
    if rng is not None and noise_std_frac > 0:
        noisy = img.astype(np.float64) + rng.normal(0.0, noise_std_frac * 255.0, img.shape)
        img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return img


# --------------------------------------------------------------------------- lidar


def _ray_box(origin: FloatArray, dirs: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Distance along each unit ray to an axis-aligned box (slab method); inf when missed or inside."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t1 = (lo - origin) * inv
        t2 = (hi - origin) * inv
    t1 = np.nan_to_num(t1, nan=-np.inf)
    t2 = np.nan_to_num(t2, nan=np.inf)
    tmin = np.minimum(t1, t2).max(axis=1)
    tmax = np.maximum(t1, t2).min(axis=1)
    hit = (tmax >= tmin) & (tmin > 1e-6)
    return np.where(hit, tmin, np.inf)


def lidar_scan(
    spec: LidarSpec,
    cars_xy_m: npt.ArrayLike,
    rng: np.random.Generator | None,
    *,
    noise_std_m: float | None = None,
    car_size_m: tuple[float, float, float] = (CAR_L_M, CAR_W_M, CAR_H_M),
) -> FloatArray:
    """Ego-frame points (n, 3) [m] of a lidar at (0, 0, z_m): road plane, the ego's chassis, car boxes.

    ``cars_xy_m`` are the cars' centres (k, 2) in the ego frame; cars are boxes
    aligned with the ego's axes standing on the road. The ego's chassis is a
    4.5 x 1.8 x 1.4 m box centred at the origin.
    """
    cars = np.asarray(cars_xy_m, dtype=float).reshape(-1, 2)
    el = np.radians(np.linspace(spec.elevation_min_deg, spec.elevation_max_deg, spec.channels))
    az = np.radians(np.arange(0.0, 360.0, spec.azimuth_step_deg))
    e, a = np.meshgrid(el, az, indexing="ij")
    dirs = np.column_stack([(np.cos(e) * np.cos(a)).ravel(), (np.cos(e) * np.sin(a)).ravel(), np.sin(e).ravel()])
    origin = np.array([0.0, 0.0, spec.z_m])
    with np.errstate(divide="ignore"):
        t_ground = np.where(dirs[:, 2] < 0, -spec.z_m / dirs[:, 2], np.inf)
    t = t_ground
    length, width, height = car_size_m
    boxes = [(np.array([-EGO_L_M / 2, -EGO_W_M / 2, 0.0]), np.array([EGO_L_M / 2, EGO_W_M / 2, EGO_H_M]))]
    boxes += [
        (np.array([cx - length / 2, cy - width / 2, 0.0]), np.array([cx + length / 2, cy + width / 2, height]))
        for cx, cy in cars
    ]
    for lo, hi in boxes:
        t = np.minimum(t, _ray_box(origin, dirs, lo, hi))
    keep = t <= spec.max_range_m
    t, dirs = t[keep], dirs[keep]
    sigma = spec.noise_std_m if noise_std_m is None else noise_std_m
    if rng is not None and sigma > 0:
        t = t + rng.normal(0.0, sigma, t.shape)
    return origin + dirs * t[:, None]


# --------------------------------------------------------------------------- the helpers' own checks


def test_lidar_ray_cast_hits_a_box_ahead_at_the_right_range() -> None:
    spec = LidarSpec(channels=1, elevation_min_deg=-3.0, elevation_max_deg=-3.0, azimuth_step_deg=90.0)
    pts = lidar_scan(spec, [(12.25, 0.0)], None)  # rear face at x = 10 m
    ahead = pts[np.argmax(pts[:, 0])]
    assert ahead[0] == pytest.approx(10.0)
    assert ahead[2] == pytest.approx(spec.z_m - 10.0 * math.tan(math.radians(3.0)))
    # Sideways and backwards the -3 deg ray clears the ego's roof and meets the road at z_m / tan(3 deg) = 36 m.
    assert len(pts) == 4


def test_render_road_paints_the_projected_lines() -> None:
    spec = CameraSpec()
    img = render_road(spec, None)
    uv = project_ground_points(np.array([[8.0, -1.6], [8.0, 1.6], [8.0, 0.0]]), spec)
    u, v = np.rint(uv).astype(int).T
    assert img[v[0], u[0]].tolist() == list(PAINT_RGB)  # solid right border
    assert img[v[2], u[2]].tolist() == list(ASPHALT_RGB)  # lane centre
    noisy = render_road(spec, np.random.default_rng(0))
    assert noisy.dtype == np.uint8
    assert float(np.std(noisy.astype(float) - img.astype(float))) == pytest.approx(0.05 * 255, rel=0.1)
