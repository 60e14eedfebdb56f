"""Lane segmentation and lane keeping from the camera (the paper's Sect. 4.2, eqs. 4-8).

Pipeline of :func:`detect_lanes`, as in the paper's Fig. 4: grayscale, Gaussian
blur, Canny edges, a triangular region of interest with its apex at the
horizon, the standard Hough transform (``cv2.HoughLines``: it returns lines in
normal form directly and accumulates the votes of all the dashes of a dashed
line into one line, which ``HoughLinesP`` would return as separate segments),
then the left and right borders of the ego's lane.

Camera model (exactly :class:`ego_sim.types.CameraSpec`): an ideal pinhole,
vertical field of view ``fovy_deg`` spanning the full image height, square
pixels, principal point at the image centre, mounted at ``(x_m, 0, z_m)`` in
the ego frame, optical axis forward and pitched down by ``pitch_down_rad``, no
roll. Image row 0 is the top row (the simulator flips MuJoCo's bottom-up read).

Pixel coordinates are OpenCV's: ``u`` = column, ``v`` = row, pixel ``(0, 0)``
is the centre of the top-left pixel, so the principal point is at
``((W-1)/2, (H-1)/2)`` and the focal length is ``f = (H/2) / tan(fovy/2)`` [px].

Line convention (every ``(rho, theta)`` this module takes or returns)::

    (u - u0) * cos(theta) + (v - v0) * sin(theta) = rho

with the origin ``(u0, v0) = ((W-1)/2, H-1)``, the centre of the image's bottom
row, and ``theta`` in ``(-pi/2, pi/2]`` (the normal points to the right half
plane). Lane borders are never horizontal in the image, so this range never
wraps for them, even when a border passes under the camera during a lane
change and turns vertical (theta = 0); OpenCV's ``[0, pi)`` wraps there. The
left border of the ego's lane has ``theta > 0``, the right border ``theta < 0``.

Why the bottom-centre origin. Near the lane centre the origin hardly matters:
``e_theta`` mostly measures the lateral offset (0.31 rad/m for the default
camera), ``e_rho`` mostly the heading (-148 px/rad), and the row-normalised
condition number of that 2x2 map is 1.1 (top-left origin) to 1.6
(bottom-centre). Far from it, it does: the left and right borders then sit
symmetrically about the origin, so eq. 8 stays symmetric and of the right sign
for errors as large as a lane change. Asked to move one lane (3.2 m) left with
the gains of :func:`lateral_gains`, the law steers +0.23 rad (left, as it must;
the linear design gives +0.12) with this origin, but -0.04 rad (right: wrong)
with OpenCV's top-left origin, whose law is also lopsided (-0.02 vs +0.07 rad
for 1.6 m right vs left).

Detection details (:func:`detect_lanes`): each border is chosen among the
Hough lines as the nearest one with paint along it on its side of the ego's
axis; a pair that is not about one lane wide loses its farther member (a car
ahead hiding the dashed line must not let the road's far edge stand in for
it); each chosen line is then refined on the brightness of its stripe, and
the weaker of two is refitted through the stronger one's vanishing point.

Control (eq. 8): ``delta = K_rho * e_rho + K_theta * e_theta`` with
``e_rho = (rho_ld - rho_l + rho_rd - rho_r) / 2`` and
``e_theta = (theta_ld - theta_l + theta_rd - theta_r) / 2``; see
:func:`steering` and, for the gains, :func:`lateral_gains`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError
from ego_sim.types import CameraSpec, FloatArray, LaneEstimate

Line = tuple[float, float]
"""An image line ``(rho [px], theta [rad])`` in this module's convention."""

_MIN_FRAC = 0.1
"""Edge pixels closer to the horizon than this fraction of the way to the bottom row
do not refine a line: there every road line is within a few px of the others."""

_REFINE_PASSES = 2
"""Fits per refinement (the second recentres the band on the first fit)."""

WHEELBASE_M = 2.7
"""Distance from the rear to the front axle of the ego car (the paper's ``l``) [m]."""


# --------------------------------------------------------------------------- camera geometry


def intrinsics(spec: CameraSpec) -> tuple[float, float, float]:
    """``(f_px, cu_px, cv_px)``: focal length and principal point [px] (OpenCV pixel-centre coordinates)."""
    f_px = (spec.height_px / 2.0) / math.tan(math.radians(spec.fovy_deg) / 2.0)
    return f_px, (spec.width_px - 1) / 2.0, (spec.height_px - 1) / 2.0


def line_origin(spec: CameraSpec) -> tuple[float, float]:
    """The origin ``(u0, v0)`` [px] of this module's ``rho``: the centre of the bottom row."""
    return (spec.width_px - 1) / 2.0, float(spec.height_px - 1)


def _camera_axes(spec: CameraSpec) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit vectors (right, down, forward) of the camera in the ego frame."""
    p = spec.pitch_down_rad
    right = np.array([0.0, -1.0, 0.0])
    down = np.array([-math.sin(p), 0.0, -math.cos(p)])
    forward = np.array([math.cos(p), 0.0, -math.sin(p)])
    return right, down, forward


def horizon_row(spec: CameraSpec) -> float:
    """Image row of the horizon, where every line parallel to the ego's axis vanishes [px]."""
    f_px, _, cv_px = intrinsics(spec)
    return cv_px - f_px * math.tan(spec.pitch_down_rad)


def project_ground_points(points_m: npt.ArrayLike, spec: CameraSpec) -> FloatArray:
    """Pixel coordinates ``(u, v)`` of ego-frame points under the pinhole model of ``spec``.

    Args:
        points_m: (n, 2) road points ``(x, y)`` at z = 0, or (n, 3) points ``(x, y, z)``,
            in the ego frame [m].
        spec: the camera.

    Returns:
        (n, 2) ``(u, v)`` [px] in OpenCV pixel-centre coordinates (row 0 at the top);
        NaN for points at or behind the camera's image plane.
    """
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise UserError(
            f"points must be an (n, 2) or (n, 3) array, got shape {pts.shape}", where="project_ground_points"
        )
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    f_px, cu, cv = intrinsics(spec)
    right, down, forward = _camera_axes(spec)
    d = pts - np.array([spec.x_m, 0.0, spec.z_m])
    zc = d @ forward
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cu + f_px * (d @ right) / zc
        v = cv + f_px * (d @ down) / zc
    bad = zc <= 1e-9
    u[bad] = np.nan
    v[bad] = np.nan
    return np.column_stack([u, v])


def _normalise(rho: float, theta: float) -> Line:
    """Bring a normal-form line to ``theta`` in (-pi/2, pi/2]."""
    theta = math.remainder(theta, 2 * math.pi)  # now in [-pi, pi]
    if theta > math.pi / 2:
        theta -= math.pi
        rho = -rho
    elif theta <= -math.pi / 2:
        theta += math.pi
        rho = -rho
    return rho, theta


def image_line_of_ground_line(y_m: float, spec: CameraSpec, *, heading_rad: float = 0.0) -> Line:
    """The image line ``(rho, theta)`` of a straight road line, exactly (pinhole model).

    The road line passes through the ego-frame point ``(0, y_m, 0)`` with direction
    ``(cos(-heading_rad), sin(-heading_rad))``: ``y_m`` is its lateral position at the
    ego's centre (left positive) [m] and ``heading_rad`` is the ego's heading relative
    to the line (left positive) [rad], so the line appears turned by ``-heading_rad``.
    """
    # Scalar arithmetic: this runs several times per camera frame in the control loop, where
    # numpy's per-call overhead on 3-vectors costs more than the geometry.
    f_px, cu, cv = intrinsics(spec)
    p = spec.pitch_down_rad
    sp, cp = math.sin(p), math.cos(p)
    ax, ay, az = -spec.x_m, y_m, -spec.z_m  # from the camera centre to the line's point
    dx, dy = math.cos(-heading_rad), math.sin(-heading_rad)
    # n = a x d (d has no z): the normal of the plane through the camera centre and the road line.
    n0, n1, n2 = -az * dy, az * dx, ax * dy - ay * dx
    # Camera axes in the ego frame: right (0, -1, 0), down (-sp, 0, -cp), forward (cp, 0, -sp).
    nx, ny, nz = -n1, -sp * n0 - cp * n2, cp * n0 - sp * n2
    norm = math.hypot(nx, ny)
    # nx (u - cu) + ny (v - cv) + nz f = 0 ; move the origin to the bottom-centre (u0, v0).
    u0, v0 = line_origin(spec)
    rho = (-nz * f_px - nx * (u0 - cu) - ny * (v0 - cv)) / norm
    return _normalise(rho, math.atan2(ny, nx))


def from_opencv(rho_px: float, theta_rad: float, spec: CameraSpec) -> Line:
    """Convert an OpenCV Hough line (origin top-left pixel, theta in [0, pi)) to this module's convention."""
    u0, v0 = line_origin(spec)
    rho = rho_px - (u0 * math.cos(theta_rad) + v0 * math.sin(theta_rad))
    return _normalise(rho, theta_rad)


def to_opencv(line: Line, spec: CameraSpec) -> tuple[float, float]:
    """Convert a line of this module's convention to OpenCV's (origin top-left pixel), e.g. for drawing."""
    rho, theta = line
    u0, v0 = line_origin(spec)
    return rho + u0 * math.cos(theta) + v0 * math.sin(theta), theta


def u_at_row(line: Line, v_px: float, spec: CameraSpec) -> float:
    """Column [px] (OpenCV coordinates) where ``line`` crosses image row ``v_px``; lines must not be horizontal."""
    rho, theta = line
    u0, v0 = line_origin(spec)
    c = math.cos(theta)
    if abs(c) < 1e-9:
        return math.nan
    return u0 + (rho - (v_px - v0) * math.sin(theta)) / c


def _ray_to_ground(u_px: float, v_px: float, spec: CameraSpec) -> tuple[float, float] | None:
    """Ego-frame road point ``(x, y)`` [m] seen at pixel ``(u, v)``, None above the horizon."""
    f_px, cu, cv = intrinsics(spec)
    sp, cp = math.sin(spec.pitch_down_rad), math.cos(spec.pitch_down_rad)
    a, b = (u_px - cu) / f_px, (v_px - cv) / f_px
    # ray = forward + a * right + b * down, with the axes of _camera_axes written out.
    rx, ry, rz = cp - b * sp, -a, -sp - b * cp
    if rz >= -1e-9:
        return None
    t = spec.z_m / -rz
    return spec.x_m + t * rx, t * ry


def ground_line_from_image_line(line: Line, spec: CameraSpec) -> tuple[float, float] | None:
    """Back-project an image line to the road: ``(y_m, heading_rad)`` as in :func:`image_line_of_ground_line`.

    Returns None if the line does not cross the image below the horizon.
    """
    vh = horizon_row(spec)
    v_lo = float(spec.height_px - 1)
    v_hi = vh + 0.35 * (v_lo - vh)
    if v_hi >= v_lo:
        return None
    p1 = _ray_to_ground(u_at_row(line, v_lo, spec), v_lo, spec)
    p2 = _ray_to_ground(u_at_row(line, v_hi, spec), v_hi, spec)
    if p1 is None or p2 is None or not all(math.isfinite(c) for c in (*p1, *p2)):
        return None
    dx, dy = p2[0] - p1[0], p2[1] - p1[1]
    if abs(dx) < 1e-9:
        return None
    slope = dy / dx
    return p1[1] - slope * p1[0], -math.atan(slope)


# --------------------------------------------------------------------------- desired lines, errors, gains


def desired_lines(spec: CameraSpec, lane_width_m: float, lateral_offset_m: float = 0.0) -> tuple[Line, Line]:
    """The borders of the seen lane as a car centred on the target, aligned with the road, would see them.

    With ``lateral_offset_m = 0`` these are the paper's desired lines: the borders
    a car centred in its lane sees. With an offset the target is the point
    ``lateral_offset_m`` left of the seen lane's centre, and the desired lines
    are where *the seen lane's* borders would appear from there: ``+lane_width_m``
    asks to be centred in the lane on the left (overtaking), and its left border
    is desired where the right border of a centred car is, shifted by one lane.
    The observed lines stay the borders of the lane the camera sees as the ego's
    (:func:`detect_lanes`); when the ego crosses into the target lane those jump
    by one lane and the caller's offset drops by one lane width
    (:func:`lane_switch`).

    Args:
        spec: the camera.
        lane_width_m: lane width [m].
        lateral_offset_m: the target relative to the seen lane's centre, left positive [m].

    Returns:
        ``((rho_ld, theta_ld), (rho_rd, theta_rd))`` in this module's convention.
    """
    if not lane_width_m > 0:
        raise UserError(f"lane width must be positive, got {lane_width_m} m", where="desired_lines")
    half = lane_width_m / 2.0
    left = image_line_of_ground_line(half - lateral_offset_m, spec)
    right = image_line_of_ground_line(-half - lateral_offset_m, spec)
    return left, right


def lane_errors(estimate: LaneEstimate, desired: tuple[Line, Line]) -> tuple[float, float] | None:
    """The paper's ``(e_rho [px], e_theta [rad])``, or None when no border was seen.

    Both borders seen: eq. 8's averages. One border seen: that border's own error
    (desired minus observed) alone. Neither: None.
    """
    (rho_ld, theta_ld), (rho_rd, theta_rd) = desired
    terms: list[tuple[float, float]] = []
    if estimate.left is not None:
        terms.append((rho_ld - estimate.left[0], theta_ld - estimate.left[1]))
    if estimate.right is not None:
        terms.append((rho_rd - estimate.right[0], theta_rd - estimate.right[1]))
    if not terms:
        return None
    if len(terms) == 2:
        return (terms[0][0] + terms[1][0]) / 2.0, (terms[0][1] + terms[1][1]) / 2.0
    return terms[0]


def steering(
    estimate: LaneEstimate,
    desired: tuple[Line, Line],
    k_rho: float,
    k_theta: float,
    *,
    max_steer_rad: float = 0.5,
    no_lines_steer_rad: float = 0.0,
) -> float:
    """Eq. 8: ``delta = K_rho * e_rho + K_theta * e_theta`` [rad], positive = turn left.

    Args:
        estimate: the detected borders.
        desired: :func:`desired_lines`.
        k_rho: ``K_rho`` [rad/px]; k_theta: ``K_theta`` [rad/rad] (see :func:`lateral_gains`).
        max_steer_rad: the result is clipped to +- this [rad].
        no_lines_steer_rad: returned when neither border is seen (the caller may
            instead hold its last command).

    With one border seen, its error alone stands for the average (:func:`lane_errors`).
    """
    errors = lane_errors(estimate, desired)
    if errors is None:
        return float(no_lines_steer_rad)
    e_rho, e_theta = errors
    delta = k_rho * e_rho + k_theta * e_theta
    return float(np.clip(delta, -max_steer_rad, max_steer_rad))


def error_jacobian(spec: CameraSpec, lane_width_m: float, *, step: float = 1e-3) -> FloatArray:
    """``J`` with ``(e_rho, e_theta) ~= J @ (e_y_m, psi_rad)`` near the lane centre (small angles).

    ``e_y_m`` is the ego's lateral offset from the lane centre (left positive) [m] and
    ``psi_rad`` its heading relative to the lane (left positive) [rad]. Computed by
    central differences of the exact projection (:func:`image_line_of_ground_line`).
    """
    half = lane_width_m / 2.0
    desired = desired_lines(spec, lane_width_m)

    def errors(e_y: float, psi: float) -> FloatArray:
        # The borders are at lane-frame y = +-half; seen from an ego at offset e_y, yawed by psi.
        # Lateral position at the ego's centre of a line at lane-frame y: (y - e_y) / cos(psi).
        est = LaneEstimate(
            0.0,
            image_line_of_ground_line((half - e_y) / math.cos(psi), spec, heading_rad=psi),
            image_line_of_ground_line((-half - e_y) / math.cos(psi), spec, heading_rad=psi),
        )
        return np.array(lane_errors(est, desired) or (math.nan, math.nan))

    j = np.empty((2, 2))
    j[:, 0] = (errors(step, 0.0) - errors(-step, 0.0)) / (2 * step)
    j[:, 1] = (errors(0.0, step) - errors(0.0, -step)) / (2 * step)
    return j


def lateral_gains(
    spec: CameraSpec,
    lane_width_m: float,
    *,
    wheelbase_m: float = WHEELBASE_M,
    spatial_freq_radpm: float = 0.12,
    damping: float = 0.9,
) -> tuple[float, float]:
    """``(K_rho [rad/px], K_theta [rad/rad])`` for eq. 8, derived from the camera geometry.

    Derivation. Near the lane centre the errors are linear in the ego's lateral
    offset ``e_y`` [m] and heading error ``psi`` [rad]: ``(e_rho, e_theta) = J (e_y, psi)``
    (:func:`error_jacobian`). The kinematic model (eqs. 4-6) linearised for small
    angles, written over the distance travelled ``s = v t`` instead of time, is
    ``de_y/ds = psi``, ``dpsi/ds = delta / l`` (rear-axle reference). The state feedback
    ``delta = -k_y e_y - k_psi psi`` gives ``e_y'' + (k_psi/l) e_y' + (k_y/l) e_y = 0``:
    a second-order response over distance with natural frequency
    ``w_s = sqrt(k_y/l)`` [rad/m] and damping ``zeta = k_psi / (2 w_s l)``, the same path
    at every speed (4-11 m/s: time constants scale with 1/v; at 11 m/s
    ``w_n = v w_s = 1.3 rad/s``, far below what a 10 Hz camera's 0.1 s delay
    disturbs). So ``k_y = l w_s^2``, ``k_psi = 2 zeta w_s l`` and eq. 8's gains are
    ``[K_rho, K_theta] = -[k_y, k_psi] J^-1``. With the paper's front-axle model
    (velocity along the front wheels, eqs. 4-5) the same gains give
    ``s^2 + (k_y + k_psi/l) s + k_y/l`` (per metre): stable for any positive gains.

    Defaults ``w_s = 0.12 rad/m``, ``zeta = 0.9``: a 3.2 m lane change settles (2%)
    in about 37 m with an initial steer of about 0.12 rad.

    Args:
        spec: the camera.
        lane_width_m: lane width [m].
        wheelbase_m: ``l`` [m].
        spatial_freq_radpm: ``w_s`` [rad/m].
        damping: ``zeta``.
    """
    if not (spatial_freq_radpm > 0 and damping > 0 and wheelbase_m > 0):
        raise UserError(
            "wheelbase, spatial frequency and damping must be positive",
            where="lateral_gains",
            hint=f"got l={wheelbase_m} m, w_s={spatial_freq_radpm} rad/m, zeta={damping}",
        )
    k_y = wheelbase_m * spatial_freq_radpm**2
    k_psi = 2.0 * damping * spatial_freq_radpm * wheelbase_m
    gains = -np.array([k_y, k_psi]) @ np.linalg.inv(error_jacobian(spec, lane_width_m))
    return float(gains[0]), float(gains[1])


def lateral_offset_from_lines(estimate: LaneEstimate, spec: CameraSpec, lane_width_m: float) -> float | None:
    """The ego's lateral offset from the centre of the lane it sees (left positive) [m], None if no border.

    Back-projects each seen border to the road (exact, not linearised); with one
    border seen the lane centre is taken half a lane width from it.
    """
    offsets: list[float] = []
    for line, sign in ((estimate.left, 1.0), (estimate.right, -1.0)):
        if line is None:
            continue
        ground = ground_line_from_image_line(line, spec)
        if ground is None:
            continue
        y_m, psi = ground
        # Lateral distance to the border measured perpendicular to the lane, at the ego's centre.
        offsets.append(-(y_m * math.cos(psi) - sign * lane_width_m / 2.0))
    if not offsets:
        return None
    return float(np.mean(offsets))


def heading_error_from_lines(estimate: LaneEstimate, spec: CameraSpec) -> float | None:
    """The ego's heading relative to the seen lane borders (left positive) [rad], None if no border."""
    headings = [
        g[1]
        for g in (ground_line_from_image_line(b, spec) for b in (estimate.left, estimate.right) if b is not None)
        if g is not None
    ]
    if not headings:
        return None
    return float(np.mean(headings))


def lane_switch(previous_offset_m: float | None, offset_m: float | None, lane_width_m: float) -> int:
    """How many lanes the lane seen as the ego's moved between two frames: +1 = now the one on the left.

    When the ego crosses a border, the borders the camera reports jump by one
    lane, and :func:`lateral_offset_from_lines` jumps by about one lane width (from
    ``+w/2`` to ``-w/2`` when crossing to the left). A caller steering to a target
    lane with ``desired_lines(..., lateral_offset_m=n * w)`` subtracts
    ``lane_switch(...) * w`` from its offset each frame.
    """
    if previous_offset_m is None or offset_m is None:
        return 0
    return round((previous_offset_m - offset_m) / lane_width_m)


# --------------------------------------------------------------------------- detection


@functools.lru_cache(maxsize=16)
def _roi_mask(spec: CameraSpec, roi_half_width_m: float, apex_margin_px: float) -> npt.NDArray[np.uint8]:
    """The triangular region of interest: apex just above the horizon, base on the bottom row."""
    h, w = spec.height_px, spec.width_px
    _, cu, _ = intrinsics(spec)
    vh = horizon_row(spec)
    bottom = _ray_to_ground(cu, float(h - 1), spec)
    if bottom is None:  # camera pitched so the bottom row sees no road: the whole lower image
        half_base_px = 4.0 * w
    else:
        uv = project_ground_points(np.array([[bottom[0], roi_half_width_m]]), spec)
        half_base_px = abs(cu - float(uv[0, 0]))
    # Extend the triangle's sides below the bottom row so the base is exactly half_base_px wide there.
    apex_v = vh - apex_margin_px
    scale = 4.0
    base_v = apex_v + scale * (h - 1 - apex_v)
    base_half = scale * half_base_px
    pts = np.array(
        [[cu, apex_v], [cu - base_half, base_v], [cu + base_half, base_v]],
        dtype=np.float64,
    )
    mask = np.zeros((h, w), dtype=np.uint8)
    cv2.fillPoly(mask, [np.round(pts * 16).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=4)
    return mask


@dataclass(frozen=True, slots=True)
class LaneDetectorParams:
    """Tuning of :func:`detect_lanes`; the defaults suit the default 320x240 camera.

    Attributes:
        roi_half_width_m: half-width of the triangular ROI's base, as road width at
            the bottom image row [m] (lines farther than this from the ego's axis are ignored).
        canny_low, canny_high: Canny hysteresis thresholds [gray levels].
        blur_sigma_px: Gaussian blur before Canny [px]; it brings the paper's 5% noise
            (12.75 gray levels) well under ``canny_low``.
        hough_votes: ``cv2.HoughLines`` accumulator threshold; None = 8% of the image
            height, low enough for a dashed line with one dash in view.
        max_heading_deg: lines must vanish within this ego heading of the road [deg].
        nms_half_width_m: a weaker line within this much road of a stronger one, or
            crossing it, below the horizon is the same stripe [m].
        refine_half_band_m: pixels within this much road of a line refine it [m].
        lane_width_m: the road's lane width [m]; two borders found farther from one
            lane apart than 25% of it are not one lane's (the farther one is dropped).
    """

    roi_half_width_m: float = 4.2
    canny_low: int = 40
    canny_high: int = 120
    blur_sigma_px: float = 1.6
    hough_votes: int | None = None
    max_heading_deg: float = 12.0
    nms_half_width_m: float = 0.6
    refine_half_band_m: float = 0.2
    lane_width_m: float = 3.2


def _rough_lines(
    image: npt.NDArray[np.uint8], spec: CameraSpec, params: LaneDetectorParams
) -> tuple[npt.NDArray[np.uint8], list[Line], float]:
    """The blurred gray image, the distinct Hough lines (strongest first, unrefined), the bottom row's scale [px/m].

    Steps: grayscale; Gaussian blur; Canny; the triangular ROI; ``cv2.HoughLines``
    (1 px, 1 deg bins); keep lines steeper than 10 deg from horizontal that
    vanish near the horizon's centre; in vote order, suppress every line that
    comes within ``nms_half_width_m`` of road of a stronger one or crosses it in
    the lower image (the other edge of the same stripe, neighbouring bins, chords
    across a stripe's wide near end).
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise UserError(
            f"expected a (H, W, 3) uint8 RGB image, got shape {image.shape} dtype {image.dtype}", where="detect_lanes"
        )
    h, w = image.shape[:2]
    if (h, w) != (spec.height_px, spec.width_px):
        raise UserError(
            f"image is {w}x{h} px but the camera spec says {spec.width_px}x{spec.height_px}", where="detect_lanes"
        )
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    blur = np.asarray(cv2.GaussianBlur(gray, (0, 0), params.blur_sigma_px), dtype=np.uint8)
    edges = np.asarray(cv2.Canny(blur, params.canny_low, params.canny_high), dtype=np.uint8)
    edges &= _roi_mask(spec, params.roi_half_width_m, apex_margin_px=4.0)
    votes = params.hough_votes if params.hough_votes is not None else max(10, int(0.08 * h))
    raw = cv2.HoughLines(edges, 1.0, math.pi / 180.0, votes)
    px_per_m = _px_per_m_at_bottom(spec)
    if raw is None:
        return blur, [], px_per_m
    f_px, cu, _ = intrinsics(spec)
    vh = horizon_row(spec)
    v_bot = float(h - 1)
    # OpenCV returns the lines by decreasing votes. Convert all to this module's convention.
    rho_cv = raw[:, 0, 0].astype(np.float64)
    th_cv = raw[:, 0, 1].astype(np.float64)
    u0, v0 = line_origin(spec)
    rho = rho_cv - (u0 * np.cos(th_cv) + v0 * np.sin(th_cv))
    flip = th_cv > math.pi / 2
    theta = np.where(flip, th_cv - math.pi, th_cv)
    rho = np.where(flip, -rho, rho)
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    steep = np.abs(theta) <= math.radians(80.0)
    # Columns of each line at a few rows from just below the horizon to the bottom row.
    rows = vh + np.array([0.0, 0.3, 0.55, 0.8, 1.0]) * (v_bot - vh)
    with np.errstate(divide="ignore", invalid="ignore"):
        cols = u0 + (rho[:, None] - (rows[None, :] - v0) * sin_t[:, None]) / cos_t[:, None]
    # Road lines vanish near the horizon's centre (ego heading within about 12 deg of the road).
    vp_band_px = f_px * math.tan(math.radians(params.max_heading_deg)) / math.cos(spec.pitch_down_rad) + 6.0
    ok = steep & (np.abs(cols[:, 0] - cu) <= vp_band_px)
    # Greedy non-maximum suppression in vote order: a weaker line that comes within
    # tol_px of a stronger one anywhere in the lower road image is the same stripe
    # (its other edge, a neighbouring bin, or a chord across the stripe's wide near end).
    frac = (rows[1:] - vh) / (v_bot - vh)
    tol_px = np.maximum(3.0, params.nms_half_width_m * px_per_m * frac)
    lower = cols[:, 1:]
    suppressed = ~ok
    accepted: list[int] = []
    while not np.all(suppressed):
        i = int(np.argmin(suppressed))  # the strongest line still standing
        accepted.append(i)
        suppressed |= _crosses(lower, lower[i], tol_px)
    rough = [(float(rho[i]), float(theta[i])) for i in accepted]
    return blur, rough, px_per_m


def _crosses(cols: FloatArray, ref: FloatArray, tol_px: FloatArray) -> npt.NDArray[np.bool_]:
    """Which lines (rows of ``cols``: columns at fixed image rows) come within ``tol_px`` of ``ref`` or cross it."""
    d = cols - ref[None, :]
    near = np.any(np.abs(d) <= tol_px, axis=1)
    sign = np.sign(d)
    crossed = np.any(sign[:, 1:] != sign[:, :-1], axis=1)
    return near | crossed | ~np.isfinite(d).all(axis=1)


def _line_from_uv(a: float, b: float, spec: CameraSpec) -> Line:
    """The line ``u = a + b v`` in this module's convention."""
    norm = math.hypot(1.0, b)
    u0, v0 = line_origin(spec)
    # u - b v = a  <=>  (u - u0) cos(t) + (v - v0) sin(t) = r with cos(t) = 1/norm, sin(t) = -b/norm.
    return _normalise((a - u0 + b * v0) / norm, math.atan2(-b / norm, 1.0 / norm))


def _band_pixels(
    line: Line, blur: npt.NDArray[np.uint8], spec: CameraSpec, vh: float, *, half_band_m: float, px_per_m: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Pixels ``(u, v, weight)`` of the painted stripe along ``line``.

    The band around the line narrows toward the horizon like the road's image
    does (``half_band_m`` of road, at least 2 px). Rows near the horizon
    (``_MIN_FRAC``), where every road line is within a few px of the others, and
    rows where the band leaves the image do not count. A pixel's weight is its
    brightness above the row's darkest band pixel (the asphalt) minus 30 gray
    levels (the blurred noise spans about +-7),
    so the weighted centre of each row is the stripe's centre whatever its width
    in pixels (Canny's edges are not: far away a stripe is one or two pixels wide
    and only one of its edges survives).
    """
    h, w = blur.shape
    v_bot = float(h - 1)
    u_h, u_b = u_at_row(line, vh, spec), u_at_row(line, v_bot, spec)
    empty = np.zeros(0)
    if not (math.isfinite(u_h) and math.isfinite(u_b)):
        return empty, empty, empty
    v_first = max(0, math.ceil(vh + _MIN_FRAC * (v_bot - vh)))
    rows = np.arange(v_first, h, dtype=np.float64)
    if len(rows) == 0:
        return empty, empty, empty
    frac = (rows - vh) / (v_bot - vh)
    u_c = u_h + frac * (u_b - u_h)
    half = np.maximum(2.0, half_band_m * px_per_m * frac)
    ok = (u_c - half >= 0.0) & (u_c + half <= w - 1.0)
    rows, u_c, half = rows[ok], u_c[ok], half[ok]
    if len(rows) == 0:
        return empty, empty, empty
    k = np.arange(-math.ceil(half.max()), math.ceil(half.max()) + 1)
    uu = np.rint(u_c)[:, None] + k[None, :]
    inside = (np.abs(uu - u_c[:, None]) <= half[:, None]) & (uu >= 0) & (uu <= w - 1)
    vals = blur[rows.astype(np.int64)[:, None], np.clip(uu, 0, w - 1).astype(np.int64)].astype(np.float64)
    bg = np.where(inside, vals, np.inf).min(axis=1)
    weight = np.where(inside, vals - bg[:, None] - 30.0, 0.0).clip(min=0.0)
    keep = weight > 0
    vv = np.broadcast_to(rows[:, None], uu.shape)
    return uu[keep], vv[keep], weight[keep]


def _is_paint(weight: FloatArray) -> bool:
    """Whether any paint is in view along a line: at least 8 pixels brighter than the asphalt.

    Lines the Hough transform finds along a boundary between two surfaces
    (asphalt and grass, a dark car and the road) carry no paint and are passed
    over.
    """
    return len(weight) >= 8


def _refine(
    line: Line,
    blur: npt.NDArray[np.uint8],
    spec: CameraSpec,
    vh: float,
    *,
    half_band_m: float,
    px_per_m: float,
    first: tuple[FloatArray, FloatArray, FloatArray] | None = None,
) -> tuple[Line, int]:
    """Weighted least-squares line ``u = a + b v`` through the stripe along ``line``; also its pixel count.

    ``first``: :func:`_band_pixels` of ``line`` if already computed.
    """
    count = 0
    for k in range(_REFINE_PASSES):
        if k == 0 and first is not None:
            u, v, wt = first
        else:
            u, v, wt = _band_pixels(line, blur, spec, vh, half_band_m=half_band_m, px_per_m=px_per_m)
        if len(u) < 8 or np.ptp(v) < 4:
            break
        count = len(u)
        sw = wt.sum()
        vm, um = (wt @ v) / sw, (wt @ u) / sw
        dv, du = v - vm, u - um
        b = float((wt * dv) @ du / ((wt * dv) @ dv))
        line = _line_from_uv(um - b * vm, b, spec)
    return line, count


def _refit_through(
    line: Line,
    vp: tuple[float, float],
    blur: npt.NDArray[np.uint8],
    spec: CameraSpec,
    vh: float,
    *,
    half_band_m: float,
    px_per_m: float,
) -> Line:
    """Weighted least-squares line through the vanishing point ``vp`` = (u, v) [px] and the stripe along ``line``."""
    for _ in range(1):
        u, v, wt = _band_pixels(line, blur, spec, vh, half_band_m=half_band_m, px_per_m=px_per_m)
        if len(u) < 4:
            break
        du, dv = u - vp[0], v - vp[1]
        b = float((wt * dv) @ du / ((wt * dv) @ dv))
        line = _line_from_uv(vp[0] - b * vp[1], b, spec)
    return line


@functools.lru_cache(maxsize=16)
def _px_per_m_at_bottom(spec: CameraSpec) -> float:
    """Horizontal image scale at the bottom row for road points [px/m]."""
    f_px, cu, _ = intrinsics(spec)
    bottom = _ray_to_ground(cu, float(spec.height_px - 1), spec)
    if bottom is None:
        return f_px / 5.0
    uv = project_ground_points(np.array([[bottom[0], 1.0]]), spec)
    return abs(cu - float(uv[0, 0]))


def _check_width(left: Line, right: Line, spec: CameraSpec, lane_width_m: float) -> tuple[Line | None, Line | None]:
    """Keep both borders only if they are about one lane apart on the road (within 25%).

    Otherwise one of them is another line (the far edge of the road when the
    lane line is hidden behind a car ahead, say): the one nearer the ego's axis
    is kept.
    """
    gl, gr = ground_line_from_image_line(left, spec), ground_line_from_image_line(right, spec)
    if gl is None or gr is None:
        return left, right
    width = (gl[0] - gr[0]) * math.cos(0.5 * (gl[1] + gr[1]))
    if abs(width - lane_width_m) <= 0.25 * lane_width_m:
        return left, right
    return (left, None) if abs(gl[0]) <= abs(gr[0]) else (None, right)


def select_ego_lane(
    lines: list[Line], spec: CameraSpec, accept: Callable[[Line], bool] | None = None
) -> tuple[Line | None, Line | None]:
    """The ego lane's (left, right) borders among ``lines``.

    Every road point left of the ego's axis projects left of the image's centre
    column, whatever the heading; so the left border is the line crossing the
    bottom row (about 2 m ahead of the ego for the default camera) closest to
    the centre column on its left, the right border the closest on its right.
    With ``accept``, lines it refuses are passed over for the next one out.
    """
    cu = (spec.width_px - 1) / 2.0
    v_bot = float(spec.height_px - 1)
    left: list[tuple[float, Line]] = []
    right: list[tuple[float, Line]] = []
    for line in lines:
        du = u_at_row(line, v_bot, spec) - cu
        if not math.isfinite(du):
            continue
        (left if du < 0 else right).append((abs(du), line))

    def nearest(side: list[tuple[float, Line]]) -> Line | None:
        for _, line in sorted(side, key=lambda t: t[0]):
            if accept is None or accept(line):
                return line
        return None

    return nearest(left), nearest(right)


def candidate_lines(
    image: npt.NDArray[np.uint8], spec: CameraSpec, params: LaneDetectorParams | None = None
) -> list[Line]:
    """Every distinct road line found in the frame, refined, strongest first (e.g. for drawing)."""
    p = params or LaneDetectorParams()
    blur, rough, px_per_m = _rough_lines(image, spec, p)
    vh = horizon_row(spec)
    return [_refine(li, blur, spec, vh, half_band_m=p.refine_half_band_m, px_per_m=px_per_m)[0] for li in rough]


def detect_lanes(
    image: npt.NDArray[np.uint8], spec: CameraSpec, time_s: float, params: LaneDetectorParams | None = None
) -> LaneEstimate:
    """The borders of the ego's lane in an RGB frame (the paper's Fig. 4).

    Args:
        image: (H, W, 3) uint8 RGB, row 0 at the top, as rendered with ``spec``.
        spec: the camera that took it.
        time_s: the frame's time [s], copied into the estimate.
        params: detector tuning (:class:`LaneDetectorParams`).

    Returns:
        ``LaneEstimate(time_s, left, right)`` with ``(rho [px], theta [rad])`` in this
        module's convention (origin at the bottom-row centre, theta in (-pi/2, pi/2]);
        a border not found is None. The borders are chosen among the Hough lines
        (:func:`select_ego_lane`), passing over lines with no paint in view along
        them and dropping the farther border when the two are not about one lane
        apart (``lane_width_m``), then refined by least squares on their edge pixels
        (``refine_half_band_m``): a weighted least-squares fit to the brightness of the
        stripe along each (the Hough bins alone are off by a few px and about
        0.05 rad under the paper's noise). With both borders found, the less
        supported one is refitted through the point where the better one meets the
        horizon row (their common vanishing point on a flat straight road).
    """
    p = params or LaneDetectorParams()
    blur, rough, px_per_m = _rough_lines(image, spec, p)
    vh = horizon_row(spec)
    kw = {"half_band_m": p.refine_half_band_m, "px_per_m": px_per_m}

    seen: dict[Line, tuple[FloatArray, FloatArray, FloatArray]] = {}

    def painted(line: Line) -> bool:
        seen[line] = _band_pixels(line, blur, spec, vh, **kw)
        return _is_paint(seen[line][2])

    left, right = select_ego_lane(rough, spec, painted)
    if left is None and right is None:
        return LaneEstimate(time_s=float(time_s), left=None, right=None)
    if left is not None and right is not None:
        left, right = _check_width(left, right, spec, p.lane_width_m)
    fit_l = None if left is None else _refine(left, blur, spec, vh, first=seen.get(left), **kw)
    fit_r = None if right is None else _refine(right, blur, spec, vh, first=seen.get(right), **kw)
    lines: list[Line | None] = [None if fit_l is None else fit_l[0], None if fit_r is None else fit_r[0]]
    if fit_l is not None and fit_r is not None:
        # Both borders vanish at one point of the horizon row. The better supported
        # border fixes it; the other, often a dashed line with one dash in view, is
        # refitted through it (one parameter instead of two).
        strong, weak = (fit_l[0], 1) if fit_l[1] >= fit_r[1] else (fit_r[0], 0)
        u_vp = u_at_row(strong, vh, spec)
        weak_line = lines[weak]
        if math.isfinite(u_vp) and weak_line is not None:
            lines[weak] = _refit_through(weak_line, (u_vp, vh), blur, spec, vh, **kw)
    return LaneEstimate(time_s=float(time_s), left=lines[0], right=lines[1])
