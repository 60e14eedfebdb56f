"""Lane segmentation from the camera (the paper's Sect. 4.2, Fig. 4): the borders of the ego's lane.

Pipeline of :func:`detect_lanes`, as in the paper's Fig. 4: grayscale, Gaussian
blur, Canny edges, a triangular region of interest with its apex at the
horizon, the standard Hough transform (``cv2.HoughLines``: it returns lines in
normal form directly and accumulates the votes of all the dashes of a dashed
line into one line, which ``HoughLinesP`` would return as separate segments),
then the left and right borders of the ego's lane.

The camera model, pixel coordinates and the ``(rho, theta)`` line convention of
every line this module takes or returns are :mod:`ego_sim.geometry.camera`'s.
Steering by these lines (eq. 8) is control's: :mod:`ego_sim.control.lateral`.

Detection details (:func:`detect_lanes`): each border is chosen among the
Hough lines as the nearest one with paint along it on its side of the ego's
axis; a pair that is not about one lane wide loses its farther member (a car
ahead hiding the dashed line must not let the road's far edge stand in for
it); each chosen line is then refined on the brightness of its stripe, and
the weaker of two is refitted through the stronger one's vanishing point.

Frame to frame (:class:`LaneTracker`, what the episode's observer runs): the
previous frame's two borders are refined on the new frame's stripes directly,
and the whole pipeline runs only when that fails or every tenth frame.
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
from ego_sim.geometry.camera import (
    Line,
    ground_line_from_image_line,
    horizon_row,
    intrinsics,
    line_origin,
    normalise,
    project_ground_points,
    ray_to_ground,
    u_at_row,
)
from ego_sim.types import CameraSpec, FloatArray, LaneEstimate

_MIN_FRAC = 0.1
"""Edge pixels closer to the horizon than this fraction of the way to the bottom row
do not refine a line: there every road line is within a few px of the others."""

_REFINE_PASSES = 2
"""Fits per refinement (the second recentres the band on the first fit)."""


@functools.lru_cache(maxsize=16)
def _roi_mask(spec: CameraSpec, roi_half_width_m: float, apex_margin_px: float) -> npt.NDArray[np.uint8]:
    """The triangular region of interest: apex just above the horizon, base on the bottom row."""
    h, w = spec.height_px, spec.width_px
    _, cu, _ = intrinsics(spec)
    vh = horizon_row(spec)
    bottom = ray_to_ground(cu, float(h - 1), spec)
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


_CROP_EXTRA_PX = 8
"""Rows above the ROI's top row that are blurred and edge-detected beyond those the edges inside it
depend on (:func:`_crop_row`)."""


def _blur_reach_px(sigma_px: float) -> int:
    """How far a blurred pixel reads on each side [px]: half of the kernel ``cv2.GaussianBlur`` takes for
    an 8-bit image given only sigma (``round(6 sigma + 1)``, made odd)."""
    return (round(sigma_px * 6 + 1) | 1) // 2


@functools.lru_cache(maxsize=16)
def _crop_row(spec: CameraSpec, roi_half_width_m: float, blur_sigma_px: float) -> int:
    """The first image row lane detection reads (0: the whole frame).

    Below row ``top + r`` of a frame cut at ``top`` the blur is the whole frame's (``r``:
    :func:`_blur_reach_px`), below ``top + r + 1`` Canny's Sobel gradients, below ``top + r + 2``
    its non-maximum suppression, hence its edge candidates; only its hysteresis can chain across the
    cut, which :func:`_roi_edges` checks on row ``top + r + 2``. The cut is ``_CROP_EXTRA_PX`` rows
    higher than the ROI's top row needs.
    """
    mask = _roi_mask(spec, roi_half_width_m, apex_margin_px=4.0)
    rows = np.flatnonzero(mask.any(axis=1))
    first = int(rows[0]) if len(rows) else 0
    top = first - (_blur_reach_px(blur_sigma_px) + 3 + _CROP_EXTRA_PX)
    return top if top > 0 else 0


def _checked(image: npt.NDArray[np.uint8], spec: CameraSpec) -> None:
    """That ``image`` is a frame of the camera ``spec``, else a :class:`UserError`."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise UserError(
            f"expected a (H, W, 3) uint8 RGB image, got shape {image.shape} dtype {image.dtype}", where="detect_lanes"
        )
    h, w = image.shape[:2]
    if (h, w) != (spec.height_px, spec.width_px):
        raise UserError(
            f"image is {w}x{h} px but the camera spec says {spec.width_px}x{spec.height_px}", where="detect_lanes"
        )


def _blurred(
    image: npt.NDArray[np.uint8], spec: CameraSpec, params: LaneDetectorParams, top: int = 0
) -> npt.NDArray[np.uint8]:
    """The frame in gray, blurred (every later step reads this), after checking it is the camera's.

    Only rows from ``top`` down are computed (the rows above are 0); from ``top +``
    :func:`_blur_reach_px` down they are the whole frame's blur bit for bit (the blur is per pixel,
    over its neighbourhood).
    """
    _checked(image, spec)
    blur = np.zeros(image.shape[:2], dtype=np.uint8)
    gray = cv2.cvtColor(image[top:], cv2.COLOR_RGB2GRAY)
    cv2.GaussianBlur(gray, (0, 0), params.blur_sigma_px, dst=blur[top:])
    return blur


def _sobel(gray: npt.NDArray[np.uint8]) -> tuple[cv2.typing.MatLike, cv2.typing.MatLike]:
    """The 3x3 Sobel derivatives (horizontal, vertical) Canny takes of ``gray``: edge pixels replicated
    beyond the border, int16 (at most 4 * 255 each)."""
    dx, dy = cv2.spatialGradient(gray, ksize=3, borderType=cv2.BORDER_REPLICATE)
    return dx, dy


def _row_gradient(gray: npt.NDArray[np.uint8], dx: cv2.typing.MatLike, dy: cv2.typing.MatLike, i: int) -> int:
    """The largest ``|dx| + |dy|`` of 3x3 Sobel on row ``i`` (not an end row) of ``gray``, edge pixels
    replicated or reflected (reflect-101) beyond the border; ``dx``, ``dy``: :func:`_sobel` of ``gray``."""
    grad = int((np.abs(dx[i]) + np.abs(dy[i])).max())
    # Reflected, only the end columns differ: there the horizontal derivative is 0 and the vertical
    # one weighs the inner neighbour twice.
    d = gray[i + 1].astype(np.int32) - gray[i - 1]
    w = len(d)
    return max(grad, abs(2 * int(d[0] + d[1])), abs(2 * int(d[w - 1] + d[w - 2])))


def _roi_edges(
    image: npt.NDArray[np.uint8],
    blur: npt.NDArray[np.uint8],
    spec: CameraSpec,
    params: LaneDetectorParams,
    top: int,
) -> npt.NDArray[np.uint8]:
    """Canny's edges inside the triangular ROI, full frame size: those of the whole frame bit for bit.

    Canny runs on ``blur``'s rows from ``top`` (:func:`_crop_row`) down. Below row ``g = top + r + 2``
    (``r``: :func:`_blur_reach_px`) its edge candidates are the whole frame's; hysteresis could still
    link a weak edge there to a strong one above through row ``g``, so if any pixel of row ``g`` has a
    gradient reaching ``canny_low`` (Canny's own Sobel, either border rule), the whole frame's blur and
    Canny are run instead.

    Canny is handed its Sobel gradients (:func:`_sobel`, the ones it computes itself from an image):
    ``cv2.spatialGradient`` takes both in one pass, and the check reads row ``g``'s from them.
    """
    mask = _roi_mask(spec, params.roi_half_width_m, apex_margin_px=4.0)
    edges = np.zeros_like(blur)
    dx, dy = _sobel(blur[top:])
    g = _blur_reach_px(params.blur_sigma_px) + 2  # row g of the crop
    if top > 0 and _row_gradient(blur[top:], dx, dy, g) >= params.canny_low:
        top = 0
        blur = _blurred(image, spec, params)
        dx, dy = _sobel(blur)
    cv2.Canny(dx, dy, params.canny_low, params.canny_high, edges=edges[top:])
    edges &= mask
    return edges


@dataclass(frozen=True, slots=True)
class _HoughGeometry:
    """What :func:`_rough_lines` derives from the camera and the tuning alone (per frame it is the same).

    ``dv``: the offsets from the line origin's row [px] (1 x 5) of the rows, from just below the
    horizon to the bottom one, at which each line's column is taken; ``tol_px``: the suppression
    tolerance on the lower four [px]; ``vp_band_px``: how far from the
    centre column ``cu`` a road line may cross the first of them [px]; ``steep_rad``: the largest
    ``|theta|`` of a line kept (10 deg from horizontal); ``votes``: the Hough threshold.
    """

    votes: int
    u0: float
    v0: float
    cu: float
    steep_rad: float
    dv: FloatArray
    tol_px: FloatArray
    vp_band_px: float


@functools.lru_cache(maxsize=16)
def _hough_geometry(spec: CameraSpec, params: LaneDetectorParams) -> _HoughGeometry:
    """:class:`_HoughGeometry` of ``spec`` and ``params`` (read-only arrays)."""
    h = spec.height_px
    f_px, cu, _ = intrinsics(spec)
    vh = horizon_row(spec)
    v_bot = float(h - 1)
    u0, v0 = line_origin(spec)
    rows = vh + np.array([0.0, 0.3, 0.55, 0.8, 1.0]) * (v_bot - vh)
    frac = (rows[1:] - vh) / (v_bot - vh)
    tol_px = np.maximum(3.0, params.nms_half_width_m * _px_per_m_at_bottom(spec) * frac)
    geometry = _HoughGeometry(
        votes=params.hough_votes if params.hough_votes is not None else max(10, int(0.08 * h)),
        u0=u0,
        v0=v0,
        cu=cu,
        steep_rad=math.radians(80.0),
        dv=(rows - v0)[None, :],
        tol_px=tol_px,
        # Road lines vanish near the horizon's centre (ego heading within about 12 deg of the road).
        vp_band_px=f_px * math.tan(math.radians(params.max_heading_deg)) / math.cos(spec.pitch_down_rad) + 6.0,
    )
    for a in (geometry.dv, geometry.tol_px):
        a.flags.writeable = False
    return geometry


def _rough_lines(edges: npt.NDArray[np.uint8], spec: CameraSpec, params: LaneDetectorParams) -> list[Line]:
    """The distinct Hough lines of the ROI's edges (strongest first, unrefined).

    Steps (after Canny and the triangular ROI, :func:`_roi_edges`): ``cv2.HoughLines``
    (1 px, 1 deg bins); keep lines steeper than 10 deg from horizontal that
    vanish near the horizon's centre; in vote order, suppress every line that
    comes within ``nms_half_width_m`` of road of a stronger one or crosses it in
    the lower image (the other edge of the same stripe, neighbouring bins, chords
    across a stripe's wide near end).
    """
    g = _hough_geometry(spec, params)
    raw = cv2.HoughLines(edges, 1.0, math.pi / 180.0, g.votes)
    if raw is None:
        return []
    # OpenCV returns the lines by decreasing votes. Convert all to the line convention of geometry.camera.
    rho_th = raw.reshape(-1, 2).astype(np.float64)
    rho_cv, th_cv = rho_th[:, 0], rho_th[:, 1]
    rho = rho_cv - (g.u0 * np.cos(th_cv) + g.v0 * np.sin(th_cv))
    flip = th_cv > math.pi / 2
    theta = np.where(flip, th_cv - math.pi, th_cv)
    rho = np.where(flip, -rho, rho)
    # Columns of each steep line at a few rows from just below the horizon to the bottom row.
    steep = (np.abs(theta) <= g.steep_rad).nonzero()[0]
    th_s = theta[steep]
    cols = g.u0 + (rho[steep, None] - g.dv * np.sin(th_s)[:, None]) / np.cos(th_s)[:, None]
    near_vp = (np.abs(cols[:, 0] - g.cu) <= g.vp_band_px).nonzero()[0]
    candidates = steep[near_vp]  # the others can neither stand nor suppress
    lower = cols[near_vp, 1:]
    # Greedy non-maximum suppression in vote order: a weaker line that comes within
    # tol_px of a stronger one anywhere in the lower road image is the same stripe
    # (its other edge, a neighbouring bin, or a chord across the stripe's wide near end);
    # a line stands beside a stronger one only if it is more than tol_px to the same side of it
    # on every row (neither near it nor crossing it). The columns are finite: the lines are steep.
    # Multiplying each row by the sign of its first offset turns "all > tol_px or all < -tol_px" into
    # "all > tol_px" (negation is exact); the lines still standing are kept in order, the strongest first.
    every = np.logical_and.reduce
    accepted: list[int] = []
    while len(candidates):
        accepted.append(int(candidates[0]))
        d = lower - lower[0]
        d *= np.sign(d[:, :1])
        standing = every(d > g.tol_px, axis=1).nonzero()[0]
        candidates, lower = candidates[standing], lower[standing]
    return [(float(rho[i]), float(theta[i])) for i in accepted]


def _line_from_uv(a: float, b: float, spec: CameraSpec) -> Line:
    """The line ``u = a + b v`` in the line convention of :mod:`ego_sim.geometry.camera`."""
    norm = math.hypot(1.0, b)
    u0, v0 = line_origin(spec)
    # u - b v = a  <=>  (u - u0) cos(t) + (v - v0) sin(t) = r with cos(t) = 1/norm, sin(t) = -b/norm.
    return normalise((a - u0 + b * v0) / norm, math.atan2(-b / norm, 1.0 / norm))


def _no_pixels() -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`_band_pixels` of a line with no band in the image."""
    empty = np.zeros(0)
    return empty, empty, empty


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
    # u_at_row at the horizon and the bottom row, sharing the line's cosine and sine.
    rho, theta = line
    u0, v0 = line_origin(spec)
    c = math.cos(theta)
    if abs(c) < 1e-9:
        return _no_pixels()
    s = math.sin(theta)
    u_h, u_b = u0 + (rho - (vh - v0) * s) / c, u0 + (rho - (float(h - 1) - v0) * s) / c
    if not (math.isfinite(u_h) and math.isfinite(u_b)):
        return _no_pixels()
    band = _band_offsets(h, w, vh, half_band_m, px_per_m)
    u_c = u_h + band.frac * (u_b - u_h)
    # The rows whose whole band is in the image (u_c - half >= 0 is u_c >= half for finite floats).
    kept_rows = ((u_c >= band.row_half) & (u_c + band.row_half <= w - 1.0)).nonzero()[0]
    if len(kept_rows) == 0:
        return _no_pixels()
    # Each row's candidate columns: its band's centre pixel +- its own reach (ceil of its
    # half-width), the rows one after the other (row-major, columns ascending, as the stripe's
    # fit sums them).
    i0, i1 = int(kept_rows[0]), int(kept_rows[-1]) + 1
    if i1 - i0 == len(kept_rows):  # one run of rows (the band leaves the image at one end): slices
        e0, e1 = band.starts[i0], band.ends[i1 - 1]
        length, u_c = band.length[i0:i1], u_c[i0:i1]
        first = band.first[i0:i1] - e0
        k, half_e, base, v = band.k[e0:e1], band.half[e0:e1], band.base[e0:e1], band.v[e0:e1]
    else:
        ok = np.zeros(len(u_c), dtype=bool)
        ok[kept_rows] = True
        sel = np.repeat(ok, band.length)
        length, u_c = band.length[ok], u_c[ok]
        first = np.cumsum(length) - length
        k, half_e, base, v = band.k[sel], band.half[sel], band.base[sel], band.v[sel]
    u_ce = np.repeat(u_c, length)
    uu = np.rint(u_ce)
    uu += k
    # A pixel within the half-width of a row whose whole band is in the image is in the image.
    dist = uu - u_ce
    np.abs(dist, out=dist)
    outside = np.greater(dist, half_e).view(np.uint8)
    np.negative(outside, out=outside)  # 255 outside the band, 0 inside
    idx = uu.astype(np.int64)
    idx += base
    vals = blur.reshape(-1).take(idx, mode="clip")
    # The asphalt: each row's darkest pixel inside (every row has some, its half-width being >= 2 px).
    bg = np.minimum.reduceat(vals | outside, first)
    vals &= ~outside  # 0 outside: never above the asphalt
    above = vals.astype(np.int16)
    above -= np.repeat(bg, length)
    keep = (above > 30).nonzero()[0]
    return uu.take(keep), v.take(keep), np.subtract(above.take(keep), 30.0, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class _Band:
    """The candidate pixels of a band over :func:`_band_rows`' rows, flattened row by row (read-only
    arrays): per row its first element and count; per element its column offset from the row's
    centre pixel [px], the row's half-width [px], the row's first index in the flattened image and
    the row [px]. Per row also (:func:`_band_rows`) its fraction of the way from the horizon to the
    bottom row and its half-width [px]; its first element and one past its last as Python ints."""

    first: npt.NDArray[np.int64]
    length: npt.NDArray[np.int64]
    k: FloatArray
    half: FloatArray
    base: npt.NDArray[np.int64]
    v: FloatArray
    frac: FloatArray
    row_half: FloatArray
    starts: list[int]
    ends: list[int]


@functools.lru_cache(maxsize=64)
def _band_offsets(h: int, w: int, vh: float, half_band_m: float, px_per_m: float) -> _Band:
    """:class:`_Band` of a ``w`` px wide image ``h`` rows high (see :func:`_band_rows`)."""
    rows, frac, half = _band_rows(h, vh, half_band_m, px_per_m)
    reach = np.ceil(half).astype(np.int64)
    length = 2 * reach + 1
    first = np.cumsum(length) - length
    k = (np.arange(int(length.sum())) - np.repeat(first + reach, length)).astype(np.float64)
    band = _Band(
        first,
        length,
        k,
        np.repeat(half, length),
        np.repeat(rows.astype(np.int64) * w, length),
        np.repeat(rows, length),
        frac,
        half,
        first.tolist(),
        (first + length).tolist(),
    )
    for a in (band.first, band.length, band.k, band.half, band.base, band.v):
        a.flags.writeable = False
    return band


@functools.lru_cache(maxsize=16)
def _band_top(spec: CameraSpec, blur_sigma_px: float) -> int:
    """The first row to blur for :func:`_band_pixels` to read the whole frame's blur on every row it reads."""
    return max(0, math.ceil(_band_v_first(spec.height_px, horizon_row(spec))) - _blur_reach_px(blur_sigma_px))


def _band_v_first(h: int, vh: float) -> int:
    """The first row a band spans (``_MIN_FRAC`` of the way from the horizon row ``vh`` to the bottom one)."""
    return max(0, math.ceil(vh + _MIN_FRAC * (h - 1.0 - vh)))


@functools.lru_cache(maxsize=64)
def _band_rows(h: int, vh: float, half_band_m: float, px_per_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The rows a band spans (from ``_MIN_FRAC`` below the horizon down), their fraction of the way
    from the horizon to the bottom row, and the band's half-width on each [px] (read-only)."""
    v_bot = float(h - 1)
    rows = np.arange(_band_v_first(h, vh), h, dtype=np.float64)
    frac = (rows - vh) / (v_bot - vh)
    half = np.maximum(2.0, half_band_m * px_per_m * frac)
    for a in (rows, frac, half):
        a.flags.writeable = False
    return rows, frac, half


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
        if len(u) < 8 or v[-1] - v[0] < 4:  # v ascends (the pixels are row by row): its peak to peak
            break
        count = len(u)
        sw = wt.sum()
        vm, um = wt.dot(v) / sw, wt.dot(u) / sw  # ndarray.dot: the dot product @ takes, with less overhead
        dv, du = v - vm, u - um
        wdv = wt * dv
        b = float(wdv.dot(du) / wdv.dot(dv))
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
    u, v, wt = _band_pixels(line, blur, spec, vh, half_band_m=half_band_m, px_per_m=px_per_m)
    if len(u) < 4:
        return line
    du, dv = u - vp[0], v - vp[1]
    wdv = wt * dv
    b = float(wdv.dot(du) / wdv.dot(dv))
    return _line_from_uv(vp[0] - b * vp[1], b, spec)


@functools.lru_cache(maxsize=16)
def _px_per_m_at_bottom(spec: CameraSpec) -> float:
    """Horizontal image scale at the bottom row for road points [px/m]."""
    f_px, cu, _ = intrinsics(spec)
    bottom = ray_to_ground(cu, float(spec.height_px - 1), spec)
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
        ``LaneEstimate(time_s, left, right)`` with ``(rho [px], theta [rad])`` in the
        line convention of :mod:`ego_sim.geometry.camera` (origin at the bottom-row
        centre, theta in (-pi/2, pi/2]); a border not found is None. The borders are chosen among the Hough lines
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
    top = _crop_row(spec, p.roi_half_width_m, p.blur_sigma_px)
    blur = _blurred(image, spec, p, top)
    return _detect(_roi_edges(image, blur, spec, p, top), blur, spec, time_s, p)


def _detect(
    edges: npt.NDArray[np.uint8], blur: npt.NDArray[np.uint8], spec: CameraSpec, time_s: float, p: LaneDetectorParams
) -> LaneEstimate:
    """:func:`detect_lanes` on the ROI's edges and the blurred gray frame (its rows from the ROI's top down)."""
    rough = _rough_lines(edges, spec, p)
    vh = horizon_row(spec)
    kw = {"half_band_m": p.refine_half_band_m, "px_per_m": _px_per_m_at_bottom(spec)}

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
        lines = _through_one_vanishing_point(fit_l, fit_r, blur, spec, vh, kw)
    return LaneEstimate(time_s=float(time_s), left=lines[0], right=lines[1])


def _through_one_vanishing_point(
    fit_l: tuple[Line, int],
    fit_r: tuple[Line, int],
    blur: npt.NDArray[np.uint8],
    spec: CameraSpec,
    vh: float,
    kw: dict[str, float],
) -> list[Line | None]:
    """Both borders vanish at one point of the horizon row. The better supported border
    fixes it; the other, often a dashed line with one dash in view, is refitted through it
    (one parameter instead of two)."""
    lines: list[Line | None] = [fit_l[0], fit_r[0]]
    strong, weak = (fit_l[0], 1) if fit_l[1] >= fit_r[1] else (fit_r[0], 0)
    u_vp = u_at_row(strong, vh, spec)
    weak_line = lines[weak]
    if math.isfinite(u_vp) and weak_line is not None:
        lines[weak] = _refit_through(weak_line, (u_vp, vh), blur, spec, vh, **kw)
    return lines


class LaneTracker:
    """:func:`detect_lanes` with the previous frame's borders as a prior.

    When the last frame found both borders, each is refined on the new frame's stripe
    around it (the same weighted fit as a Hough line's, ``refine_half_band_m`` either side),
    and the pair is kept if both still have paint along them, stay on their sides of the
    image's centre column and are about one lane apart; then the weaker is refitted through
    the stronger's vanishing point, as :func:`detect_lanes` does. Otherwise, and every
    ``full_every`` frames in any case, the frame goes through :func:`detect_lanes`' whole
    pipeline (Canny, Hough, the nearest painted line on each side). The prior skips Canny,
    the Hough transform and the choice among its lines.

    Unlike the whole pipeline it keeps a dashed border whose dashes are too few for a Hough
    line (a gap near the car, the line the car straddles in a lane change): through the
    other border's vanishing point a dash far ahead still places it. The keeper then sees
    both borders more often and settles in the new lane sooner (the paper campaign's slow
    overtakes: one border only in 2-7 % of a lane change's frames instead of 12-20 %).

    Args:
        spec: the camera.
        params: detector tuning (:class:`LaneDetectorParams`).
        full_every: run the whole pipeline at least every this many frames.
    """

    def __init__(self, spec: CameraSpec, params: LaneDetectorParams | None = None, *, full_every: int = 10) -> None:
        if full_every < 1:
            raise UserError(f"full_every must be at least 1, got {full_every}", where="LaneTracker")
        self.spec = spec
        self.params = params or LaneDetectorParams()
        self.full_every = int(full_every)
        self._prior: tuple[Line, Line] | None = None
        self._since_full = 0
        self.full_frames = 0
        """Frames that went through the whole pipeline (the others followed the prior)."""

    def detect(self, image: npt.NDArray[np.uint8], time_s: float) -> LaneEstimate:
        """The borders of the ego's lane in ``image`` (see :func:`detect_lanes` for the returned lines)."""
        p, spec = self.params, self.spec
        top = _crop_row(spec, p.roi_half_width_m, p.blur_sigma_px)
        estimate = None
        if self._prior is not None and self._since_full < self.full_every - 1:
            # Following reads the stripes only: the blur of the rows they span.
            band_top = _band_top(spec, p.blur_sigma_px)
            blur = _blurred(image, spec, p, band_top)
            estimate = self._follow(blur, time_s, *self._prior)
            if estimate is None and band_top > top:
                blur = _blurred(image, spec, p, top)
        else:
            blur = _blurred(image, spec, p, top)
        if estimate is None:
            estimate = _detect(_roi_edges(image, blur, spec, p, top), blur, spec, time_s, p)
            self.full_frames += 1
            self._since_full = 0
        else:
            self._since_full += 1
        left, right = estimate.left, estimate.right
        self._prior = (left, right) if left is not None and right is not None else None
        return estimate

    def _follow(self, blur: npt.NDArray[np.uint8], time_s: float, left: Line, right: Line) -> LaneEstimate | None:
        spec, p = self.spec, self.params
        vh = horizon_row(spec)
        kw = {"half_band_m": p.refine_half_band_m, "px_per_m": _px_per_m_at_bottom(spec)}
        fit_l = _refine(left, blur, spec, vh, first=None, **kw)
        fit_r = _refine(right, blur, spec, vh, first=None, **kw)
        if fit_l[1] == 0 or fit_r[1] == 0:  # no paint along one of them now
            return None
        cu, v_bot = (spec.width_px - 1) / 2.0, float(spec.height_px - 1)
        if not u_at_row(fit_l[0], v_bot, spec) < cu < u_at_row(fit_r[0], v_bot, spec):  # a border crossed the axis
            return None
        kept = _check_width(fit_l[0], fit_r[0], spec, p.lane_width_m)
        if kept[0] is None or kept[1] is None:
            return None
        lines = _through_one_vanishing_point(fit_l, fit_r, blur, spec, vh, kw)
        return LaneEstimate(time_s=float(time_s), left=lines[0], right=lines[1])
