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
    return pinhole(spec).image_line(y_m, heading_rad)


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
    return pinhole(spec).ground_line(line)


class Pinhole:
    """:func:`image_line_of_ground_line` and :func:`ground_line_from_image_line` for one camera, with the
    constants of its spec worked out once (the same expressions as :func:`intrinsics`, :func:`line_origin`,
    :func:`horizon_row`, :func:`u_at_row` and :func:`ray_to_ground`, so the same results bit for bit):
    the control loop converts lines several times per camera frame, where recomputing them cost more
    than the geometry."""

    __slots__ = ("_cp", "_cu", "_du", "_dv", "_f_px", "_rows", "_sp", "_u0", "_x_m", "_z_m", "spec")

    def __init__(self, spec: CameraSpec) -> None:
        self.spec = spec
        f_px, cu, cv = intrinsics(spec)
        u0, v0 = line_origin(spec)
        p = spec.pitch_down_rad
        self._f_px, self._sp, self._cp = f_px, math.sin(p), math.cos(p)
        self._cu, self._u0, self._du, self._dv = cu, u0, u0 - cu, v0 - cv
        self._x_m, self._z_m = spec.x_m, spec.z_m
        # ground_line's two rows (the bottom row, and 35 % of the way up to the horizon) and what
        # u_at_row and ray_to_ground need of each: (row - v0, the ray's forward part, the distance
        # along the ray to the road), or None when a row is above the horizon (or they are not apart).
        vh = horizon_row(spec)
        v_lo = float(spec.height_px - 1)
        v_hi = vh + 0.35 * (v_lo - vh)
        rows: list[tuple[float, float, float]] = []
        for v_px in (v_lo, v_hi):
            b = (v_px - cv) / f_px
            rx, rz = self._cp - b * self._sp, -self._sp - b * self._cp
            if rz < -1e-9:
                rows.append((v_px - v0, rx, self._z_m / -rz))
        self._rows = (rows[0], rows[1]) if v_hi < v_lo and len(rows) == 2 else None

    def image_line(self, y_m: float, heading_rad: float = 0.0) -> Line:
        """:func:`image_line_of_ground_line` for this camera."""
        sp, cp = self._sp, self._cp
        ax, ay, az = -self._x_m, y_m, -self._z_m  # from the camera centre to the line's point
        dx, dy = math.cos(-heading_rad), math.sin(-heading_rad)
        # n = a x d (d has no z): the normal of the plane through the camera centre and the road line.
        n0, n1, n2 = -az * dy, az * dx, ax * dy - ay * dx
        # Camera axes in the ego frame: right (0, -1, 0), down (-sp, 0, -cp), forward (cp, 0, -sp).
        nx, ny, nz = -n1, -sp * n0 - cp * n2, cp * n0 - sp * n2
        norm = math.hypot(nx, ny)
        # nx (u - cu) + ny (v - cv) + nz f = 0 ; move the origin to the bottom-centre (u0, v0).
        rho = (-nz * self._f_px - nx * self._du - ny * self._dv) / norm
        return normalise(rho, math.atan2(ny, nx))

    def ground_line(self, line: Line) -> tuple[float, float] | None:
        """:func:`ground_line_from_image_line` for this camera."""
        rows = self._rows
        if rows is None:
            return None
        rho, theta = line
        c = math.cos(theta)
        if abs(c) < 1e-9:  # u_at_row's NaN, which ray_to_ground turns into a point at NaN
            return None
        s = math.sin(theta)
        u0, cu, f_px, x_m = self._u0, self._cu, self._f_px, self._x_m
        (dv1, rx1, t1), (dv2, rx2, t2) = rows
        # u_at_row on each row, then ray_to_ground: the ray's y is -a, a = (u - cu) / f.
        x1, y1 = x_m + t1 * rx1, t1 * -((u0 + (rho - dv1 * s) / c - cu) / f_px)
        x2, y2 = x_m + t2 * rx2, t2 * -((u0 + (rho - dv2 * s) / c - cu) / f_px)
        isfinite = math.isfinite
        if not (isfinite(x1) and isfinite(y1) and isfinite(x2) and isfinite(y2)):
            return None
        dx, dy = x2 - x1, y2 - y1
        if abs(dx) < 1e-9:
            return None
        slope = dy / dx
        return y1 - slope * x1, -math.atan(slope)


_PINHOLES: dict[CameraSpec, Pinhole] = {}


def pinhole(spec: CameraSpec) -> Pinhole:
    """The :class:`Pinhole` of ``spec``, made once per spec."""
    cam = _PINHOLES.get(spec)
    if cam is None:
        if len(_PINHOLES) >= 64:
            _PINHOLES.clear()
        cam = _PINHOLES[spec] = Pinhole(spec)
    return cam
