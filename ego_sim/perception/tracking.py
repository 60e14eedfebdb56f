"""Other cars from the 3D lidar (the paper's Sect. 4.2, "Vehicles Speed Estimation").

The paper's three steps, each a small function over arrays:

1. :func:`filter_points`: drop ground points (by height) and the ego's own body
   (a bounding box); also points beyond a range.
2. :func:`cluster`: group the remaining points into cars with K-means
   (scikit-learn) and turn each cluster into an estimate of the car's *centre*.
3. :class:`Tracker`: one constant-velocity Kalman filter (:class:`KalmanFilter`) per car,
   associated frame to frame.

All coordinates are the ego frame of ``ego_sim.types``: x forward, y left, z up,
origin at the ego's footprint centre on the road [m].

Choosing k (:func:`cluster_labels`). Points closer than a link distance
(default 1.0 m, growing with range to 1.5 lidar azimuth steps so a far car's
sparse points stay linked; measured between the means of 0.25 m grid cells)
belong to the same object: the connected components of that radius graph are
the candidate objects. Two cars side by side in adjacent lanes (3.2 m apart,
1.4 m of gap) never link. Then

* components whose union fits one car's footprint (axis-aligned with the ego:
  x extent <= length + 0.6 m, y extent <= width + 0.6 m) are merged: a car whose
  visible faces came apart (a gap at a corner, a far car's sparse columns);
* a component that does not fit a car is cut at its widest empty interval along
  its oversize axis, recursively, until every part fits (cars queued, or side by
  side, closer than the link distance); parts that then fit together are merged
  again (a far car's sparse side face can hold wider gaps than the gap between
  two cars).

So k = the number of car-sized groups, and K-means (scikit-learn) then
clusters the whole cloud with that k, started from the groups' means
(``n_init = 1``, ``random_state`` from the caller's seed: the same input gives
the same labels; when Lloyd's first assignment step from those means already
reproduces the groups, K-means has converged and scikit-learn is not called).
K-means' labels are kept if every cluster still fits a car;
otherwise (K-means' Voronoi cells can steal the end of a long side face from
a car near another) the groups' labels are. With k = 1 the K-means solution
is the mean and scikit-learn is not called.

Centre from the visible faces (:func:`car_centre`). A roof lidar only sees the
faces turned to it, so a cluster's mean lies between the car's centre and the
ego. With cars parallel to the ego, per axis: if the whole cluster is ahead
(x_min > 0), its rear face is visible and the centre is ``x_rear + length/2``;
if it is behind (x_max < 0) the centre is ``x_front - length/2``; if it spans
x = 0, its side face is seen end to end and the centre is the midpoint. The
same rule with the width gives y. The rules agree where they meet, so the
estimate moves continuously as a car passes. A face's coordinate is the
median of the cluster's points within 0.25 m of its 5th-percentile extreme
(robust to the 0.1 m range noise).

Tracking (:class:`Tracker`). Each track's Kalman state is (x, y, vx, vy) with
the position in the current ego frame and the velocity *over the ground*,
expressed in ego axes: the other cars keep their speed while the ego brakes
or accelerates, so a constant-velocity model fits them, and the ego's own
motion between scans (speed ``v_e``, yaw rate ``w_e``, from odometry) enters
as a known input: ``p' = R(-w_e dt) (p + v dt - (v_e dt, 0))``,
``v' = R(-w_e dt) v``. :class:`ego_sim.types.Track` reports the velocity
*relative to the ego*, in ego axes: ``vx_rel = vx - v_e``, ``vy_rel = vy``; the
absolute speed of a car ahead is ``vx_rel + v_e``. (``vx_rel`` leaves out the
apparent motion ``-w_e x p`` that the ego's own rotation gives everything.)
Cars are assumed parallel to the ego for the centre rule; while the ego is
yawed by psi (a lane change) a centre can be off by up to ``length/2 * sin(psi)``
laterally (0.2 m at 0.1 rad).

Association: the Hungarian algorithm (:func:`min_cost_matching`)
on the Euclidean distance between predicted track positions and the new
centres, pairs farther than the gate (default 3.0 m) refused. Birth: every
unmatched centre starts a tentative track, its velocity initialised to the
ego's (relative velocity 0, std 4 m/s). A track is confirmed after
``confirm_hits`` (default 2) updates and deleted after ``max_misses``
(default 3) scans in a row without a measurement (a tentative track at its
first miss). ``update`` returns the confirmed tracks.
"""

from __future__ import annotations

import contextlib
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ego_sim import vtypes
from ego_sim.errors import UserError
from ego_sim.types import FloatArray, Track

IntArray = npt.NDArray[np.int64]

_GRID_M = 0.25


def car_size_m(length_m: float | None = None, width_m: float | None = None) -> tuple[float, float]:
    """A car's footprint (length, width) [m]: as given, else SUMO's ``car`` type (``ego_sim.vtypes``)."""
    if length_m is None or width_m is None:
        car = vtypes.car()
        length_m = car.length_m if length_m is None else length_m
        width_m = car.width_m if width_m is None else width_m
    return length_m, width_m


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


def _as_points(points_m: npt.ArrayLike, where: str, dims: tuple[int, ...] = (2, 3)) -> FloatArray:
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
    pts = _as_points(points_m, "filter_points", (3,))
    box = ego_box or EgoBox()
    z = pts[:, 2]
    # Most of a scan is road: test the rest only on what is above it.
    pts = pts[(z > ground_z_m) & (z <= max_z_m)]
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    inside = (x >= box.x_min_m) & (x <= box.x_max_m) & (y >= box.y_min_m) & (y <= box.y_max_m) & (z <= box.z_max_m)
    return pts[~inside & (np.hypot(x, y) <= max_range_m)]


def _seed_of(rng_or_seed: int | np.random.Generator) -> int:
    if isinstance(rng_or_seed, np.random.Generator):
        return int(rng_or_seed.integers(0, 2**31 - 1))
    return int(rng_or_seed) & 0x7FFFFFFF


def _fits(xy: FloatArray, length_m: float, width_m: float, slack_m: float) -> bool:
    ext = xy.max(axis=0) - xy.min(axis=0)
    return bool(ext[0] <= length_m + slack_m and ext[1] <= width_m + slack_m)


def cluster_labels(
    points_m: npt.ArrayLike,
    rng_or_seed: int | np.random.Generator,
    *,
    link_m: float = 1.0,
    azimuth_step_deg: float = 1.0,
    car_length_m: float | None = None,
    car_width_m: float | None = None,
    slack_m: float = 0.6,
    max_k: int = 12,
) -> IntArray:
    """Cluster label (0..k-1) of each filtered point; k by the rule of the module docstring.

    Args:
        points_m: (n, 2) or (n, 3) filtered points [m]; only x and y are used.
        rng_or_seed: an int seed or a Generator (one draw) for K-means' ``random_state``.
        link_m: link distance near the ego [m]; far away it grows to 1.5 azimuth steps.
        azimuth_step_deg: the lidar's horizontal resolution [deg].
        car_length_m, car_width_m: a car's footprint [m].
        slack_m: tolerance on the footprint for noise and slight yaw [m].
        max_k: at most this many clusters per component.
    """
    car_length_m, car_width_m = car_size_m(car_length_m, car_width_m)
    pts = _as_points(points_m, "cluster")
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    seed = _seed_of(rng_or_seed)
    xy = pts[:, :2]
    # Two points link if closer than the larger of their link radii.
    # Link on a 0.25 m grid (cell means) rather than point pairs: a near car's dense
    # side face has hundreds of points on a few dozen cells.
    ij = np.floor(xy / _GRID_M).astype(np.int64)
    # One integer per cell (cells within +-2**20 * 0.25 m of the ego).
    key = (ij[:, 0] + (1 << 20)) * (1 << 21) + (ij[:, 1] + (1 << 20))
    cell_keys, inverse = np.unique(key, return_inverse=True)
    m = len(cell_keys)
    counts = np.bincount(inverse, minlength=m).astype(np.float64)
    cells = np.column_stack([np.bincount(inverse, weights=xy[:, i], minlength=m) / counts for i in (0, 1)])
    radius = np.maximum(link_m, 1.5 * np.hypot(cells[:, 0], cells[:, 1]) * math.radians(azimuth_step_deg))
    pairs = _near_pairs(cells, float(radius.max()))
    if len(pairs):
        d = np.hypot(*(cells[pairs[:, 0]] - cells[pairs[:, 1]]).T)
        pairs = pairs[d <= np.maximum(radius[pairs[:, 0]], radius[pairs[:, 1]])]
    comp = _components(m, pairs)[inverse]
    order = np.argsort(comp, kind="stable")
    bounds = np.flatnonzero(np.diff(comp[order])) + 1
    groups = [np.sort(g) for g in np.split(order, bounds)]
    groups = _merge_fitting(groups, xy, car_length_m, car_width_m, slack_m)
    parts: list[IntArray] = []
    for g in groups:
        parts.extend(_split_oversize(g, xy, car_length_m, car_width_m, slack_m, max_k))
    parts = _merge_fitting(parts, xy, car_length_m, car_width_m, slack_m)
    parts.sort(key=lambda g: int(g.min()))
    labels = np.empty(n, dtype=np.int64)
    for c, g in enumerate(parts):
        labels[g] = c
    k = len(parts)
    if k == 1:
        return labels
    # K-means over the whole cloud, started from the groups' means (so n_init = 1 and the
    # result is deterministic); kept only if every cluster still fits a car.
    init = np.array([xy[g].mean(axis=0) for g in parts])
    # Lloyd's first assignment step from these means: if it reproduces the groups,
    # the means do not move and K-means has converged on the groups already.
    d2 = ((xy[:, None, :] - init[None, :, :]) ** 2).sum(axis=2)
    if np.array_equal(np.argmin(d2, axis=1), labels):
        return labels
    km_labels = _kmeans_labels(xy, init, seed)
    members = [np.flatnonzero(km_labels == c) for c in range(k)]
    if all(len(m) and _fits(xy[m], car_length_m, car_width_m, slack_m) for m in members):
        return km_labels
    return labels


def _near_pairs(xy: FloatArray, reach_m: float) -> IntArray:
    """Index pairs (k, 2) of the points of ``xy`` whose x differ by at most ``reach_m`` [m] (a
    superset of the pairs within ``reach_m`` of each other; the caller measures them).

    A sweep along x: a scan's few hundred cells spread along the road, so this is far
    fewer pairs than all of them (and needs no spatial index, nor SciPy's import).
    """
    n = len(xy)
    order = np.argsort(xy[:, 0], kind="stable")
    xs = xy[order, 0]
    # The margin keeps a pair exactly reach_m apart in x however the sum rounds.
    end = np.searchsorted(xs, xs + (reach_m + 1e-9), side="right")
    count = end - np.arange(n) - 1
    total = int(count.sum())
    first = np.repeat(np.arange(n), count)
    second = first + 1 + (np.arange(total) - np.repeat(np.cumsum(count) - count, count))
    return np.column_stack([order[first], order[second]])


def _components(n: int, pairs: npt.NDArray[np.integer]) -> IntArray:
    """Connected-component label of each of ``n`` nodes linked by ``pairs`` (k, 2), numbered in the
    order of each component's lowest node (as SciPy's ``connected_components`` numbers them).

    Every node takes the lowest node index it is linked to, then follows those pointers to their
    end (pointer jumping), until nothing changes: each node then holds its component's lowest node.
    """
    root = np.arange(n)
    if len(pairs) == 0:
        return root
    i, j = pairs[:, 0], pairs[:, 1]
    while True:
        low = np.minimum(root[i], root[j])
        new = root.copy()
        np.minimum.at(new, i, low)
        np.minimum.at(new, j, low)
        while True:  # a pointer always goes to a lower node, so this ends
            jumped = new[new]
            if np.array_equal(jumped, new):
                break
            new = jumped
        if np.array_equal(new, root):
            break
        root = new
    _, labels = np.unique(root, return_inverse=True)
    return np.asarray(labels, dtype=np.int64).reshape(-1)


def _kmeans_labels(xy: FloatArray, init: FloatArray, seed: int) -> IntArray:
    """scikit-learn's K-means labels of ``xy`` started from the means ``init`` (Lloyd, 20 iterations).

    scikit-learn is imported here, the first time a scan needs it (about one scan in thirty
    in the paper's scenes): importing it costs a worker about 1 s (it pulls in SciPy's
    statistics and pandas), more than the rest of the perception's imports together.
    """
    import sklearn
    from sklearn.cluster import KMeans

    with _single_thread(), sklearn.config_context(assume_finite=True, skip_parameter_validation=True):
        km = KMeans(n_clusters=len(init), init=init, n_init=1, max_iter=20, random_state=seed).fit(xy)
    return np.asarray(km.labels_, dtype=np.int64)


@functools.cache
def _thread_controller() -> Any:
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _single_thread() -> contextlib.AbstractContextManager[object]:
    """OpenMP limited to one thread: scikit-learn's K-means on a few hundred points is
    ~1 ms on one thread and up to 100x slower when its threads share busy cores."""
    return _thread_controller().limit(limits=1, user_api="openmp")


def _merge_fitting(
    groups: list[IntArray], xy: FloatArray, length_m: float, width_m: float, slack_m: float
) -> list[IntArray]:
    """Merge, nearest pairs first, groups whose union fits one car's footprint.

    The nearest pair is the one whose union's extents (x plus y) are smallest; of equal ones,
    the first in the order of the groups. A scan has a handful of groups: plain floats.
    """
    groups = list(groups)
    if len(groups) < 2:
        return groups
    max_x, max_y = length_m + slack_m, width_m + slack_m
    lo = [xy[g].min(axis=0).tolist() for g in groups]
    hi = [xy[g].max(axis=0).tolist() for g in groups]
    while len(groups) > 1:
        best, pick = math.inf, None
        n = len(groups)
        for i in range(n - 1):
            (lx, ly), (hx, hy) = lo[i], hi[i]
            for j in range(i + 1, n):
                ex = max(hx, hi[j][0]) - min(lx, lo[j][0])
                ey = max(hy, hi[j][1]) - min(ly, lo[j][1])
                if ex <= max_x and ey <= max_y and ex + ey < best:
                    best, pick = ex + ey, (i, j)
        if pick is None:
            break
        i, j = pick
        groups[i] = np.concatenate([groups[i], groups[j]])
        lo[i] = [min(lo[i][0], lo[j][0]), min(lo[i][1], lo[j][1])]
        hi[i] = [max(hi[i][0], hi[j][0]), max(hi[i][1], hi[j][1])]
        del groups[j], lo[j], hi[j]
    return groups


def _split_oversize(
    g: IntArray, xy: FloatArray, length_m: float, width_m: float, slack_m: float, max_parts: int
) -> list[IntArray]:
    """Split a group bigger than a car at its widest gap along the oversize axis, recursively.

    Cars queue along the road, so the gap between two of them is the widest empty
    interval of the group's points along x (or y for cars side by side closer
    than the link distance).
    """
    if len(g) < 2 or max_parts <= 1 or _fits(xy[g], length_m, width_m, slack_m):
        return [g]
    ext = xy[g].max(axis=0) - xy[g].min(axis=0)
    axis = 0 if ext[0] - length_m >= ext[1] - width_m else 1
    order = g[np.argsort(xy[g, axis], kind="stable")]
    gaps = np.diff(xy[order, axis])
    cut = int(np.argmax(gaps)) + 1
    left, right = np.sort(order[:cut]), np.sort(order[cut:])
    return _split_oversize(left, xy, length_m, width_m, slack_m, max_parts - 1) + _split_oversize(
        right, xy, length_m, width_m, slack_m, max_parts - 1
    )


def _face(vs: FloatArray, low: bool) -> float:
    """Coordinate of the face nearest the ego along one axis: robust extreme of sorted ``vs``."""
    n = len(vs)
    if low:
        q = vs[int(0.05 * (n - 1))]
        return _sorted_median(vs[: int(np.searchsorted(vs, q + 0.25, side="right"))])
    q = vs[math.ceil(0.95 * (n - 1))]
    return _sorted_median(vs[int(np.searchsorted(vs, q - 0.25, side="left")) :])


def _sorted_median(vs: FloatArray) -> float:
    """``np.median`` of a sorted array, read off its middle (the mean of the middle two, as NumPy's)."""
    n = len(vs)
    if n % 2:
        return float(vs[n // 2])
    return (float(vs[n // 2 - 1]) + float(vs[n // 2])) / 2


def car_centre(
    points_xy_m: npt.ArrayLike, *, car_length_m: float | None = None, car_width_m: float | None = None
) -> tuple[float, float]:
    """The centre (x, y) [m] of a car whose visible faces produced ``points_xy_m`` (see module docstring)."""
    car_length_m, car_width_m = car_size_m(car_length_m, car_width_m)
    xy = _as_points(points_xy_m, "car_centre")[:, :2]
    if len(xy) == 0:
        raise UserError("a car cluster needs at least one point", where="car_centre")
    n = len(xy)
    out = []
    for axis, size in ((0, car_length_m), (1, car_width_m)):
        vs = np.sort(xy[:, axis])
        lo, hi = vs[int(0.02 * (n - 1))], vs[math.ceil(0.98 * (n - 1))]
        if lo > 0.0:
            out.append(_face(vs, low=True) + size / 2)
        elif hi < 0.0:
            out.append(_face(vs, low=False) - size / 2)
        else:
            out.append((float(vs[0]) + float(vs[-1])) / 2)
    return out[0], out[1]


def cluster(
    points_m: npt.ArrayLike,
    rng_or_seed: int | np.random.Generator,
    *,
    car_length_m: float | None = None,
    car_width_m: float | None = None,
    min_points: int = 3,
    link_m: float = 1.0,
    azimuth_step_deg: float = 1.0,
) -> FloatArray:
    """Centres (k, 2) [m] of the cars in a filtered cloud, sorted by x then y.

    Clusters with fewer than ``min_points`` points are ignored (stray returns).
    See :func:`cluster_labels` and :func:`car_centre`.
    """
    car_length_m, car_width_m = car_size_m(car_length_m, car_width_m)
    pts = _as_points(points_m, "cluster")
    labels = cluster_labels(
        pts,
        rng_or_seed,
        link_m=link_m,
        azimuth_step_deg=azimuth_step_deg,
        car_length_m=car_length_m,
        car_width_m=car_width_m,
    )
    centres = [
        car_centre(pts[labels == c], car_length_m=car_length_m, car_width_m=car_width_m)
        for c in range(int(labels.max()) + 1 if len(labels) else 0)
        if np.count_nonzero(labels == c) >= min_points
    ]
    if not centres:
        return np.zeros((0, 2))
    arr = np.array(centres, dtype=np.float64)
    return arr[np.lexsort((arr[:, 1], arr[:, 0]))]


def min_cost_matching(cost: FloatArray) -> list[tuple[int, int]]:
    """The (row, column) pairs, sorted by row, that match min(n, m) rows of the (n, m) ``cost``
    to distinct columns at the least total cost (the linear assignment problem; what SciPy's
    ``linear_sum_assignment`` solves).

    The Hungarian algorithm with potentials (Kuhn and Munkres; one shortest augmenting path
    per row, O(n^2 m)) on plain floats: a tracker matches a handful of tracks to a handful of
    centres, where this costs tens of microseconds and needs no SciPy import. Where two
    matchings tie exactly, which one is returned may differ from SciPy's.
    """
    transposed = cost.shape[0] > cost.shape[1]
    a = (cost.T if transposed else cost).tolist()
    n, m = len(a), len(a[0]) if len(a) else 0
    u = [0.0] * (n + 1)  # row potentials (1-based; index 0 is the virtual start)
    v = [0.0] * (m + 1)  # column potentials
    row_of = [0] * (m + 1)  # 1-based row matched to each column, 0 = free
    way = [0] * (m + 1)
    for i in range(1, n + 1):
        row_of[0] = i
        j0 = 0
        slack = [math.inf] * (m + 1)
        used = [False] * (m + 1)
        while True:  # grow the tree of tight edges from row i until it reaches a free column
            used[j0] = True
            i0 = row_of[j0]
            costs, ui0 = a[i0 - 1], u[i0]
            delta, j1 = math.inf, 0
            for j in range(1, m + 1):
                if not used[j]:
                    reduced = costs[j - 1] - ui0 - v[j]
                    if reduced < slack[j]:
                        slack[j], way[j] = reduced, j0
                    if slack[j] < delta:
                        delta, j1 = slack[j], j
            for j in range(m + 1):
                if used[j]:
                    u[row_of[j]] += delta
                    v[j] -= delta
                else:
                    slack[j] -= delta
            j0 = j1
            if row_of[j0] == 0:
                break
        while j0:  # flip the augmenting path
            j1 = way[j0]
            row_of[j0] = row_of[j1]
            j0 = j1
    pairs = [(row_of[j] - 1, j - 1) for j in range(1, m + 1) if row_of[j]]
    return sorted((c, r) for r, c in pairs) if transposed else sorted(pairs)


# --------------------------------------------------------------------------- Kalman tracking


class KalmanFilter:
    """A linear Kalman filter: filterpy's ``KalmanFilter.predict`` / ``update`` (no control input,
    no fading memory, the Joseph-form covariance update), the same NumPy calls in the same order,
    so the same numbers bit for bit; without filterpy's bookkeeping and its import of SciPy's
    statistics (about 0.4 s of a worker's start-up).

    Attributes:
        x: the state (n,); P: its covariance (n, n).
    """

    __slots__ = ("P", "x")

    def __init__(self, x: FloatArray, P: FloatArray) -> None:
        self.x = x
        self.P = P

    def predict(self, F: FloatArray, Q: FloatArray) -> None:
        """Propagate through ``x' = F x`` with process noise covariance ``Q``."""
        self.x = np.dot(F, self.x)
        self.P = np.dot(np.dot(F, self.P), F.T) + Q

    def update(self, z: FloatArray, H: FloatArray, R: FloatArray) -> None:
        """Correct with the measurement ``z = H x + v``, ``v ~ N(0, R)``."""
        y = z - np.dot(H, self.x)
        PHT = np.dot(self.P, H.T)
        S = np.dot(H, PHT) + R
        K = np.dot(PHT, np.linalg.inv(S))
        self.x = self.x + np.dot(K, y)
        I_KH = np.eye(len(self.x)) - np.dot(K, H)
        self.P = np.dot(np.dot(I_KH, self.P), I_KH.T) + np.dot(np.dot(K, R), K.T)


@dataclass(slots=True)
class _TrackState:
    id: int
    kf: KalmanFilter
    born_s: float
    hits: int = 1
    misses: int = 0


class Tracker:
    """Constant-velocity Kalman tracks of car centres (see the module docstring).

    Args:
        dt_s: nominal scan period [s] (used when ``update`` is first called).
        meas_std_m: std of a centre measurement per axis [m].
        accel_std_mps2: std of the other cars' acceleration (white-noise model) [m/s^2].
        init_vel_std_mps: std of a new track's velocity around the ego's [m/s].
        gate_m: association gate on the predicted-to-measured distance [m].
        confirm_hits: measurements before a track is reported.
        max_misses: consecutive scans without a measurement before a track is dropped.
    """

    def __init__(
        self,
        dt_s: float,
        *,
        meas_std_m: float = 0.15,
        accel_std_mps2: float = 1.0,
        init_vel_std_mps: float = 4.0,
        gate_m: float = 3.0,
        confirm_hits: int = 2,
        max_misses: int = 3,
    ) -> None:
        if not dt_s > 0:
            raise UserError(f"the scan period must be positive, got {dt_s} s", where="Tracker")
        if confirm_hits < 1 or max_misses < 1:
            raise UserError("confirm_hits and max_misses must be at least 1", where="Tracker")
        self.dt_s = float(dt_s)
        self.meas_std_m = float(meas_std_m)
        self.accel_std_mps2 = float(accel_std_mps2)
        self.init_vel_std_mps = float(init_vel_std_mps)
        self.gate_m = float(gate_m)
        self.confirm_hits = int(confirm_hits)
        self.max_misses = int(max_misses)
        self._tracks: list[_TrackState] = []
        self._next_id = 0
        self._last_time_s: float | None = None
        self._last_ego_speed_mps = 0.0
        self._h = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
        self._r = np.eye(2) * self.meas_std_m**2

    def _new_filter(self, xy: FloatArray, ego_speed_mps: float) -> KalmanFilter:
        return KalmanFilter(
            np.array([xy[0], xy[1], ego_speed_mps, 0.0]),
            np.diag([self.meas_std_m**2, self.meas_std_m**2, self.init_vel_std_mps**2, self.init_vel_std_mps**2]),
        )

    def _predict(self, dt: float, ego_speed_mps: float, ego_yaw_rate_radps: float) -> None:
        c, s = math.cos(-ego_yaw_rate_radps * dt), math.sin(-ego_yaw_rate_radps * dt)
        rot = np.array([[c, -s], [s, c]])
        f = np.zeros((4, 4))
        f[:2, :2] = rot
        f[:2, 2:] = rot * dt
        f[2:, 2:] = rot
        u = -(rot @ np.array([ego_speed_mps * dt, 0.0]))
        q1 = self.accel_std_mps2**2
        # Discrete white-noise acceleration, per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]].
        q = np.zeros((4, 4))
        for i in (0, 1):
            q[i, i] = dt**4 / 4 * q1
            q[i, i + 2] = q[i + 2, i] = dt**3 / 2 * q1
            q[i + 2, i + 2] = dt**2 * q1
        for t in self._tracks:
            t.kf.predict(f, q)
            t.kf.x[:2] += u

    def update(
        self,
        centroids: npt.ArrayLike,
        time_s: float,
        ego_speed_mps: float = 0.0,
        ego_yaw_rate_radps: float = 0.0,
    ) -> list[Track]:
        """Advance the tracks to ``time_s`` [s] and correct them with this scan's car centres.

        Args:
            centroids: (k, 2) car centres from :func:`cluster`, ego frame at ``time_s`` [m].
            time_s: the scan's time [s]; must not go backwards.
            ego_speed_mps: the ego's forward speed [m/s] (odometry).
            ego_yaw_rate_radps: the ego's yaw rate [rad/s] (odometry).

        Returns:
            The confirmed tracks, velocities relative to the ego in ego axes.
        """
        z = _as_points(centroids, "Tracker.update", (2,))
        if self._last_time_s is not None:
            dt = float(time_s) - self._last_time_s
            if dt < 0:
                raise UserError(
                    f"scan time went backwards ({time_s} s after {self._last_time_s} s)", where="Tracker.update"
                )
            if dt > 0:
                # The ego's speed over the interval: the mean of its two ends.
                v_e = 0.5 * (self._last_ego_speed_mps + float(ego_speed_mps))
                self._predict(dt, v_e, float(ego_yaw_rate_radps))
        self._last_time_s = float(time_s)
        self._last_ego_speed_mps = float(ego_speed_mps)

        matched_t: set[int] = set()
        matched_z: set[int] = set()
        if self._tracks and len(z):
            pred = np.array([t.kf.x[:2] for t in self._tracks])
            cost = np.hypot(pred[:, None, 0] - z[None, :, 0], pred[:, None, 1] - z[None, :, 1])
            for r, c in min_cost_matching(cost):
                if cost[r, c] <= self.gate_m:
                    self._tracks[r].kf.update(z[c], self._h, self._r)
                    self._tracks[r].hits += 1
                    self._tracks[r].misses = 0
                    matched_t.add(int(r))
                    matched_z.add(int(c))
        survivors: list[_TrackState] = []
        for i, t in enumerate(self._tracks):
            if i not in matched_t:
                t.misses += 1
                confirmed = t.hits >= self.confirm_hits
                if t.misses >= (self.max_misses if confirmed else 1):
                    continue
            survivors.append(t)
        for c in range(len(z)):
            if c not in matched_z:
                kf = self._new_filter(z[c], float(ego_speed_mps))
                survivors.append(_TrackState(self._next_id, kf, float(time_s)))
                self._next_id += 1
        self._tracks = survivors
        return self.tracks(float(ego_speed_mps))

    def tracks(self, ego_speed_mps: float | None = None) -> list[Track]:
        """The confirmed tracks now (velocities relative to the ego at ``ego_speed_mps``, default the last)."""
        v_e = self._last_ego_speed_mps if ego_speed_mps is None else float(ego_speed_mps)
        now = self._last_time_s if self._last_time_s is not None else 0.0
        return [
            Track(
                id=t.id,
                x_m=float(t.kf.x[0]),
                y_m=float(t.kf.x[1]),
                vx_mps=float(t.kf.x[2]) - v_e,
                vy_mps=float(t.kf.x[3]),
                age_s=now - t.born_s,
            )
            for t in self._tracks
            if t.hits >= self.confirm_hits
        ]
