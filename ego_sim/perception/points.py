"""Lidar points -> the points that can be other cars (the paper's Sect. 4.2, first step).

:func:`filter_points` drops ground points (by height) and the ego's own body
(a bounding box, :class:`EgoBox`); also points beyond a range.

All coordinates are the ego frame of ``ego_sim.types``: x forward, y left, z up,
origin at the ego's footprint centre on the road [m].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError
from ego_sim.types import FloatArray


@dataclass(frozen=True, slots=True)
class EgoBox:
    """The ego car's own body, whose lidar hits are dropped (a box around the ego origin).

    Attributes:
        x_min_m, x_max_m, y_min_m, y_max_m, z_max_m: extent in the ego frame [m];
            the defaults are the 4.5 m x 1.8 m x 1.4 m chassis plus 0.3 m (plus 0.6 m
            above the roof, where the lidar's mount is).
    """

    x_min_m: float = -2.55
    x_max_m: float = 2.55
    y_min_m: float = -1.2
    y_max_m: float = 1.2
    z_max_m: float = 2.0


_EGO_BOX = EgoBox()


def as_points(points_m: npt.ArrayLike, where: str, dims: tuple[int, ...] = (2, 3)) -> FloatArray:
    """``points_m`` as an (n, d) float array with d in ``dims`` ((0, d) if empty); else a
    :class:`~ego_sim.errors.UserError` naming ``where``."""
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.size == 0:
        return np.zeros((0, dims[-1]))
    if pts.ndim != 2 or pts.shape[1] not in dims:
        raise UserError(f"expected an (n, {' or '.join(map(str, dims))}) array of points, got {pts.shape}", where=where)
    return pts


def filter_points(
    points_m: npt.ArrayLike,
    *,
    ground_z_m: float = 0.3,
    max_z_m: float = 3.0,
    ego_box: EgoBox | None = None,
    max_range_m: float = 60.0,
) -> FloatArray:
    """Drop ground points, the ego's own points and far points; keep (m, 3) [m].

    Args:
        points_m: (n, 3) ego-frame lidar points [m].
        ground_z_m: points at or below this height are road [m]. The paper's 0.1 m
            range noise moves a road hit by at most ~0.1 m * sin(15 deg) in height
            for a lidar whose lowest channel is 15 deg down.
        max_z_m: points above this height are not cars [m].
        ego_box: the ego's body (default :class:`EgoBox`).
        max_range_m: horizontal range beyond which points are dropped [m].
    """
    pts = as_points(points_m, "filter_points", (3,))
    box = ego_box or _EGO_BOX
    # Most of a scan is road: test the rest only on what is above it (and the height's
    # upper bound there too).
    # (compress: the same rows as a boolean index, with less overhead per call)
    pts = pts.compress(pts[:, 2] > ground_z_m, axis=0)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    inside = (x >= box.x_min_m) & (x <= box.x_max_m) & (y >= box.y_min_m) & (y <= box.y_max_m) & (z <= box.z_max_m)
    return pts.compress(~inside & (z <= max_z_m) & (np.hypot(x, y) <= max_range_m), axis=0)
