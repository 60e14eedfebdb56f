"""The camera model: image lines <-> road lines, exactly (pinhole), for perception and control.

Camera model (exactly :class:`ego_sim.types.CameraSpec`): an ideal pinhole,
vertical field of view ``fovy_deg`` spanning the full image height, square
pixels, principal point at the image centre, mounted at ``(x_m, 0, z_m)`` in
the ego frame, optical axis forward and pitched down by ``pitch_down_rad``, no
roll. Image row 0 is the top row (the simulator flips MuJoCo's bottom-up read).

Pixel coordinates are OpenCV's: ``u`` = column, ``v`` = row, pixel ``(0, 0)``
is the centre of the top-left pixel, so the principal point is at
``((W-1)/2, (H-1)/2)`` and the focal length is ``f = (H/2) / tan(fovy/2)`` [px].

Line convention (every :data:`Line`, in ``LaneEstimate`` and everywhere else)::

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
symmetrically about the origin, so eq. 8 (:mod:`ego_sim.control.lateral`) stays
symmetric and of the right sign for errors as large as a lane change. Asked to
move one lane (3.2 m) left with the gains of
:func:`~ego_sim.control.lateral.lateral_gains`, the law steers +0.23 rad (left,
as it must; the linear design gives +0.12) with this origin, but -0.04 rad
(right: wrong) with OpenCV's top-left origin, whose law is also lopsided
(-0.02 vs +0.07 rad for 1.6 m right vs left).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError
from ego_sim.types import CameraSpec, FloatArray

Line = tuple[float, float]
"""An image line ``(rho [px], theta [rad])`` in this module's convention."""


def intrinsics(spec: CameraSpec) -> tuple[float, float, float]:
    """``(f_px, cu_px, cv_px)``: focal length and principal point [px] (OpenCV pixel-centre coordinates)."""
    f_px = (spec.height_px / 2.0) / math.tan(math.radians(spec.fovy_deg) / 2.0)
    return f_px, (spec.width_px - 1) / 2.0, (spec.height_px - 1) / 2.0


def line_origin(spec: CameraSpec) -> tuple[float, float]:
    """The origin ``(u0, v0)`` [px] of this module's ``rho``: the centre of the bottom row."""
    return (spec.width_px - 1) / 2.0, float(spec.height_px - 1)


def camera_axes(spec: CameraSpec) -> tuple[FloatArray, FloatArray, FloatArray]:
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
    right, down, forward = camera_axes(spec)
    d = pts - np.array([spec.x_m, 0.0, spec.z_m])
    zc = d @ forward
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cu + f_px * (d @ right) / zc
        v = cv + f_px * (d @ down) / zc
    bad = zc <= 1e-9
    u[bad] = np.nan
    v[bad] = np.nan
    return np.column_stack([u, v])


def normalise(rho: float, theta: float) -> Line:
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
    return normalise(rho, math.atan2(ny, nx))


def from_opencv(rho_px: float, theta_rad: float, spec: CameraSpec) -> Line:
    """Convert an OpenCV Hough line (origin top-left pixel, theta in [0, pi)) to this module's convention."""
    u0, v0 = line_origin(spec)
    rho = rho_px - (u0 * math.cos(theta_rad) + v0 * math.sin(theta_rad))
    return normalise(rho, theta_rad)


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


def ray_to_ground(u_px: float, v_px: float, spec: CameraSpec) -> tuple[float, float] | None:
    """Ego-frame road point ``(x, y)`` [m] seen at pixel ``(u, v)``, None above the horizon."""
    f_px, cu, cv = intrinsics(spec)
    sp, cp = math.sin(spec.pitch_down_rad), math.cos(spec.pitch_down_rad)
    a, b = (u_px - cu) / f_px, (v_px - cv) / f_px
    # ray = forward + a * right + b * down, with the axes of camera_axes written out.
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
    p1 = ray_to_ground(u_at_row(line, v_lo, spec), v_lo, spec)
    p2 = ray_to_ground(u_at_row(line, v_hi, spec), v_hi, spec)
    if p1 is None or p2 is None or not all(math.isfinite(c) for c in (*p1, *p2)):
        return None
    dx, dy = p2[0] - p1[0], p2[1] - p1[1]
    if abs(dx) < 1e-9:
        return None
    slope = dy / dx
    return p1[1] - slope * p1[0], -math.atan(slope)
