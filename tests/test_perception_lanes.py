"""Camera lane detection, and eq. 8 lane keeping closed on it, on frames synthesised with the pinhole model.

No simulator: frames come from :func:`test_perception_synth.render_road`; the
closed loop integrates the paper's kinematic model (eqs. 4-6) around the
:class:`~ego_sim.control.lateral.LaneKeeper` the episode's step loop runs.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from test_perception_synth import render_road

from ego_sim.control.lateral import LaneKeeper
from ego_sim.errors import UserError
from ego_sim.geometry.camera import (
    Line,
    ground_line_from_image_line,
    horizon_row,
    image_line_of_ground_line,
    u_at_row,
)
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


# --------------------------------------------------------------------------- following the previous frame


def _drift(n: int, start_m: float, end_m: float, seed: int) -> list[tuple[float, np.ndarray]]:
    """``n`` frames of an ego drifting from ``start_m`` to ``end_m`` left of its lane's centre (10 Hz, 10 m/s)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        offset = start_m + (end_m - start_m) * k / max(n - 1, 1)
        out.append((offset, render_road(SPEC, rng, ego_offset_m=offset, dash_phase_m=1.0 * k)))
    return out


def test_tracker_follows_the_borders_without_the_hough_transform() -> None:
    tracker = lanes.LaneTracker(SPEC, full_every=10)
    for offset, img in _drift(12, -0.4, 0.6, seed=5):
        est = tracker.detect(img, 0.0)
        assert_on_road(est.left, W / 2 - offset, 0.0)
        assert_on_road(est.right, -W / 2 - offset, 0.0)
    assert tracker.full_frames == 2  # the first frame, then the tenth after it


def test_tracker_hands_a_crossed_border_to_the_full_pipeline() -> None:
    """Drifting over the dashed line: it turns from the left border into the right one."""
    tracker = lanes.LaneTracker(SPEC, full_every=1000)
    for offset, img in _drift(12, 0.6, 2.4, seed=6):
        est = tracker.detect(img, 0.0)
        if offset < 1.2:  # the camera is over the ego lane
            assert_on_road(est.left, W / 2 - offset, 0.0)
            assert_on_road(est.right, -W / 2 - offset, 0.0)
        elif offset > 1.9:  # ... and over the left lane, whose borders these are now
            assert_on_road(est.left, 1.5 * W - offset, 0.0)
            assert_on_road(est.right, W / 2 - offset, 0.0)
    assert 1 < tracker.full_frames < 12


def test_tracker_with_full_every_one_is_detect_lanes() -> None:
    tracker = lanes.LaneTracker(SPEC, full_every=1)
    for _, img in _drift(4, -0.3, 0.3, seed=7):
        assert tracker.detect(img, 0.5) == lanes.detect_lanes(img, SPEC, 0.5)
    assert tracker.full_frames == 4


def test_tracker_is_reproducible() -> None:
    """Two trackers on the same frames give the same borders bit for bit (the episode's observer makes a new
    one every episode: an episode replayed with its seed sees the same lanes)."""
    frames = _drift(14, 0.4, 1.9, seed=9)  # following, a refresh, and a crossed border handed over
    runs = []
    for _ in range(2):
        tracker = lanes.LaneTracker(SPEC)
        runs.append(([tracker.detect(img, 0.1 * k) for k, (_, img) in enumerate(frames)], tracker.full_frames))
    assert runs[0] == runs[1]
    assert 1 < runs[0][1] < len(frames)


def test_tracker_rejects_a_bad_refresh_period() -> None:
    with pytest.raises(UserError, match="full_every"):
        lanes.LaneTracker(SPEC, full_every=0)


# --------------------------------------------------------------------------- the same numbers, computed faster


def _whole_frame_roi_edges(img: np.ndarray, spec: CameraSpec, p: lanes.LaneDetectorParams) -> np.ndarray:
    """The paper's Fig. 4 steps on the whole frame: gray, blur, Canny, the triangular ROI."""
    blur = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), (0, 0), p.blur_sigma_px)
    return cv2.Canny(blur, p.canny_low, p.canny_high) & lanes._roi_mask(spec, p.roi_half_width_m, 4.0)


def _roi_edges(img: np.ndarray, spec: CameraSpec, p: lanes.LaneDetectorParams) -> np.ndarray:
    top = lanes._crop_row(spec, p.roi_half_width_m, p.blur_sigma_px)
    return lanes._roi_edges(img, lanes._blurred(img, spec, p, top), spec, p, top)


def _pole_frame(spec: CameraSpec, p: lanes.LaneDetectorParams) -> np.ndarray:
    """A gray frame with a vertical stripe down its middle: bright (a strong edge) above the cropped rows,
    faint (weak edges only) from the cut down, so only hysteresis from above keeps its lower part."""
    top = lanes._crop_row(spec, p.roi_half_width_m, p.blur_sigma_px)
    gray = np.full((spec.height_px, spec.width_px), 90, dtype=np.uint8)
    gray[:top, 155:165] = 200
    gray[top:, 155:165] = 150
    return np.repeat(gray[:, :, None], 3, axis=2)


@pytest.mark.parametrize("sigma_px", [1.6, 3.0])
@pytest.mark.parametrize("frame", ["road", "cars", "other_camera", "pole"])
def test_roi_edges_are_the_whole_frames(frame: str, sigma_px: float) -> None:
    """Blur and Canny on the rows from just above the ROI down give the whole frame's edges inside the ROI."""
    spec = (
        CameraSpec(width_px=640, height_px=480, fovy_deg=50.0, pitch_down_rad=0.15) if frame == "other_camera" else SPEC
    )
    p = lanes.LaneDetectorParams(blur_sigma_px=sigma_px)
    rng = np.random.default_rng(4)
    img = {
        "road": lambda: render_road(spec, rng, ego_offset_m=0.4, dash_phase_m=2.0),
        "cars": lambda: render_road(spec, rng, cars_xy_m=[(7.0, 0.0), (9.0, W), (12.0, -W)]),
        "other_camera": lambda: render_road(spec, rng, heading_rad=0.08),
        "pole": lambda: _pole_frame(spec, p),
    }[frame]()
    want = _whole_frame_roi_edges(img, spec, p)
    assert np.count_nonzero(want) > 100
    np.testing.assert_array_equal(_roi_edges(img, spec, p), want)


@pytest.mark.parametrize("sigma_px", [1.6, 3.0])
def test_the_pole_frame_needs_the_whole_frame(sigma_px: float) -> None:
    """Canny on the cut frame alone loses the pole's faint part (no strong edge left to chain it to): the
    check of the cut is what keeps :func:`lanes._roi_edges` exact there."""
    p = lanes.LaneDetectorParams(blur_sigma_px=sigma_px)
    img = _pole_frame(SPEC, p)
    top = lanes._crop_row(SPEC, p.roi_half_width_m, p.blur_sigma_px)
    cut = np.zeros(img.shape[:2], dtype=np.uint8)
    cut[top:] = cv2.Canny(lanes._blurred(img, SPEC, p, top)[top:], p.canny_low, p.canny_high)
    cut &= lanes._roi_mask(SPEC, p.roi_half_width_m, 4.0)
    assert np.count_nonzero(cut) < np.count_nonzero(_whole_frame_roi_edges(img, SPEC, p))


def _frames_to_the_borders(spec: CameraSpec) -> list[np.ndarray]:
    """Gray frames with edges on every border row and column: blurred noise, and the road with cars."""
    rng = np.random.default_rng(9)
    noise = [cv2.GaussianBlur(rng.integers(0, 256, (spec.height_px, spec.width_px), dtype=np.uint8), (0, 0), s)
             for s in (0.8, 1.6, 3.0)]  # fmt: skip
    road = render_road(spec, rng, cars_xy_m=[(7.0, 0.0), (9.0, W)])
    return [*noise, cv2.GaussianBlur(cv2.cvtColor(road, cv2.COLOR_RGB2GRAY), (0, 0), 1.6)]


def test_canny_on_sobel_gradients_is_cannys_own() -> None:
    """Canny given :func:`lanes._sobel`'s gradients finds its own edges (borders included), so
    :func:`lanes._roi_edges` may hand it those."""
    p = lanes.LaneDetectorParams()
    on_borders = 0
    for gray in _frames_to_the_borders(SPEC):
        for part in (gray, gray[60:]):
            want = cv2.Canny(part, p.canny_low, p.canny_high)
            on_borders += np.count_nonzero(want[:, [0, -1]]) + np.count_nonzero(want[[0, -1], :])
            np.testing.assert_array_equal(cv2.Canny(*lanes._sobel(part), p.canny_low, p.canny_high), want)
    assert on_borders > 0


def test_row_gradient_is_sobels_under_both_border_rules() -> None:
    """The cut's check reads the largest L1 Sobel gradient of a row under either border rule."""
    rng = np.random.default_rng(3)
    grays = [*_frames_to_the_borders(SPEC), rng.integers(0, 256, (5, 40), dtype=np.uint8)]
    for gray in grays:
        dx, dy = lanes._sobel(gray)
        for i in (1, 2, gray.shape[0] // 2, gray.shape[0] - 2):
            want = 0
            for border in (cv2.BORDER_REPLICATE, cv2.BORDER_REFLECT_101):
                sx = cv2.Sobel(gray, cv2.CV_16S, 1, 0, ksize=3, borderType=border)[i].astype(np.int32)
                sy = cv2.Sobel(gray, cv2.CV_16S, 0, 1, ksize=3, borderType=border)[i].astype(np.int32)
                want = max(want, int((np.abs(sx) + np.abs(sy)).max()))
            assert lanes._row_gradient(gray, dx, dy, i) == want


@pytest.mark.parametrize("sigma_px", [1.6, 3.0])
def test_a_followed_frame_blurs_the_rows_its_bands_read(sigma_px: float) -> None:
    """:class:`lanes.LaneTracker` blurs a followed frame from ``_band_top`` down: every row a band reads is the
    whole frame's blur."""
    p = lanes.LaneDetectorParams(blur_sigma_px=sigma_px)
    img = render_road(SPEC, np.random.default_rng(8), cars_xy_m=[(6.0, 0.0)])
    whole = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), (0, 0), sigma_px)
    rows, _, _ = lanes._band_rows(
        SPEC.height_px, horizon_row(SPEC), p.refine_half_band_m, lanes._px_per_m_at_bottom(SPEC)
    )
    part = lanes._blurred(img, SPEC, p, lanes._band_top(SPEC, sigma_px))
    first = int(rows[0])
    np.testing.assert_array_equal(part[first:], whole[first:])
    assert lanes._band_top(SPEC, sigma_px) > lanes._crop_row(SPEC, p.roi_half_width_m, sigma_px)


def _dense_band_pixels(line: Line, blur: np.ndarray, vh: float, half_band_m: float, px_per_m: float) -> tuple:
    """:func:`lanes._band_pixels` written out over a rectangle of candidate pixels per row."""
    h, w = blur.shape
    u_h, u_b = u_at_row(line, vh, SPEC), u_at_row(line, float(h - 1), SPEC)
    rows, frac, half = lanes._band_rows(h, vh, half_band_m, px_per_m)
    u_c = u_h + frac * (u_b - u_h)
    ok = (u_c - half >= 0.0) & (u_c + half <= w - 1.0)
    rows, u_c, half = rows[ok], u_c[ok], half[ok]
    if len(rows) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    reach = math.ceil(half.max())
    uu = np.rint(u_c)[:, None] + np.arange(-reach, reach + 1)[None, :]
    inside = (np.abs(uu - u_c[:, None]) <= half[:, None]) & (uu >= 0) & (uu <= w - 1)
    vals = blur[rows.astype(int)[:, None], np.clip(uu, 0, w - 1).astype(int)].astype(np.float64)
    bg = np.where(inside, vals, np.inf).min(axis=1)
    weight = np.where(inside, vals - bg[:, None] - 30.0, 0.0)
    keep = weight > 0
    return uu[keep], np.repeat(rows, np.count_nonzero(keep, axis=1)), weight[keep]


def test_band_pixels_are_the_dense_bands() -> None:
    """The stripe's pixels, in the order its fit sums them, for lines across the frame and partly out of it."""
    p = lanes.LaneDetectorParams()
    vh = horizon_row(SPEC)
    px_per_m = lanes._px_per_m_at_bottom(SPEC)
    rng = np.random.default_rng(5)
    blur = lanes._blurred(render_road(SPEC, rng, ego_offset_m=0.2, dash_phase_m=3.0), SPEC, p)
    seen_partial = 0
    for y_m in np.linspace(-9.0, 9.0, 37):
        for heading_rad in (-0.2, 0.0, 0.15):
            line = image_line_of_ground_line(float(y_m), SPEC, heading_rad=heading_rad)
            got = lanes._band_pixels(line, blur, SPEC, vh, half_band_m=p.refine_half_band_m, px_per_m=px_per_m)
            want = _dense_band_pixels(line, blur, vh, p.refine_half_band_m, px_per_m)
            for g, x in zip(got, want, strict=True):
                assert g.dtype == x.dtype
                np.testing.assert_array_equal(g, x)
            seen_partial += 0 < len(np.unique(got[1])) < 100
    assert seen_partial > 0


def _reference_rough_lines(edges: np.ndarray, spec: CameraSpec, p: lanes.LaneDetectorParams) -> list[Line]:
    """:func:`lanes._rough_lines` written out: every Hough line converted and tested, then the greedy
    suppression of each weaker line that comes within the tolerance of a stronger one or crosses it."""
    h = edges.shape[0]
    votes = p.hough_votes if p.hough_votes is not None else max(10, int(0.08 * h))
    raw = cv2.HoughLines(edges, 1.0, math.pi / 180.0, votes)
    if raw is None:
        return []
    f_px, cu, _ = lanes.intrinsics(spec)
    vh, v_bot = horizon_row(spec), float(h - 1)
    rho_cv, th_cv = raw[:, 0, 0].astype(np.float64), raw[:, 0, 1].astype(np.float64)
    u0, v0 = lanes.line_origin(spec)
    rho = rho_cv - (u0 * np.cos(th_cv) + v0 * np.sin(th_cv))
    flip = th_cv > math.pi / 2
    theta, rho = np.where(flip, th_cv - math.pi, th_cv), np.where(flip, -rho, rho)
    rows = vh + np.array([0.0, 0.3, 0.55, 0.8, 1.0]) * (v_bot - vh)
    with np.errstate(divide="ignore", invalid="ignore"):
        cols = u0 + (rho[:, None] - (rows[None, :] - v0) * np.sin(theta)[:, None]) / np.cos(theta)[:, None]
    vp_band_px = f_px * math.tan(math.radians(p.max_heading_deg)) / math.cos(spec.pitch_down_rad) + 6.0
    ok = (np.abs(theta) <= math.radians(80.0)) & (np.abs(cols[:, 0] - cu) <= vp_band_px)
    frac = (rows[1:] - vh) / (v_bot - vh)
    tol_px = np.maximum(3.0, p.nms_half_width_m * lanes._px_per_m_at_bottom(spec) * frac)
    candidates = np.flatnonzero(ok)
    lower = cols[candidates, 1:]
    suppressed = np.zeros(len(candidates), dtype=bool)
    accepted: list[int] = []
    while not np.all(suppressed):
        i = int(np.argmin(suppressed))
        accepted.append(int(candidates[i]))
        d = lower - lower[i][None, :]
        sign = np.sign(d)
        near = np.any(np.abs(d) <= tol_px, axis=1)
        suppressed |= near | np.any(sign[:, 1:] != sign[:, :-1], axis=1) | ~np.isfinite(d).all(axis=1)
    return [(float(rho[i]), float(theta[i])) for i in accepted]


@pytest.mark.parametrize("nms_half_width_m", [0.6, 0.2])
def test_rough_lines_are_the_greedy_suppressions(nms_half_width_m: float) -> None:
    """The distinct Hough lines, bit for bit and in order, on frames with the ego off centre and yawed,
    cars on the road and dashes at several phases."""
    p = lanes.LaneDetectorParams(nms_half_width_m=nms_half_width_m, hough_votes=12)
    rng = np.random.default_rng(6)
    several = 0
    for k, (offset_m, heading_rad, phase_m) in enumerate(CASES):
        cars = [(8.0 + k, W * (k % 3 - 1))] if k % 2 else []
        img = render_road(
            SPEC, rng, ego_offset_m=offset_m, heading_rad=heading_rad, dash_phase_m=phase_m, cars_xy_m=cars
        )
        top = lanes._crop_row(SPEC, p.roi_half_width_m, p.blur_sigma_px)
        edges = lanes._roi_edges(img, lanes._blurred(img, SPEC, p, top), SPEC, p, top)
        want = _reference_rough_lines(edges, SPEC, p)
        assert lanes._rough_lines(edges, SPEC, p) == want
        several += len(want) >= 3
    assert several >= len(CASES) // 2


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
