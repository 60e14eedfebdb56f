"""Filtered lidar points -> car centres (the paper's Sect. 4.2, second step).

:func:`cluster` groups the points into cars with K-means (scikit-learn) and turns
each cluster into an estimate of the car's *centre*; :func:`cluster_labels` and
:func:`car_centre` are its two halves. Coordinates are the ego frame of
``ego_sim.types`` (x forward, y left) [m].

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
reproduces the groups, K-means has converged and scikit-learn is not called; nor
is it while no point is near a tie between two centres: then Lloyd's steps taken
here give scikit-learn's labels).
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
Cars are assumed parallel to the ego for this rule; while the ego is
yawed by psi (a lane change) a centre can be off by up to ``length/2 * sin(psi)``
laterally (0.2 m at 0.1 rad).
"""

from __future__ import annotations

import bisect
import contextlib
import functools
import itertools
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from ego_sim import vtypes
from ego_sim.errors import UserError
from ego_sim.perception.points import as_points
from ego_sim.types import FloatArray

IntArray = npt.NDArray[np.int64]
Pair = tuple[float, float]

_GRID_M = 0.25

_CELL_KEY = np.array([1 << 21, 1], dtype=np.int64)
"""A cell's (column, row) on the grid -> one integer, ordered by column then row (|row| < 2**20)."""


def car_size_m(length_m: float | None = None, width_m: float | None = None) -> tuple[float, float]:
    """A car's footprint (length, width) [m]: as given, else SUMO's ``car`` type (``ego_sim.vtypes``)."""
    if length_m is None or width_m is None:
        car = vtypes.car()
        length_m = car.length_m if length_m is None else length_m
        width_m = car.width_m if width_m is None else width_m
    return length_m, width_m


def _seed_of(rng_or_seed: int | np.random.Generator) -> int:
    if isinstance(rng_or_seed, int):  # the episode's case: a plain int is tested first
        return rng_or_seed & 0x7FFFFFFF
    if isinstance(rng_or_seed, np.random.Generator):
        return int(rng_or_seed.integers(0, 2**31 - 1))
    return int(rng_or_seed) & 0x7FFFFFFF


def _span(xy: FloatArray) -> tuple[float, float]:
    """The x and y extents of the (n >= 1, 2+) points ``xy`` [m].

    Column by column: NumPy reduces a column several times faster than it reduces an (n, 2)
    array along its rows (and a maximum is the same either way).
    """
    x, y = xy[:, 0], xy[:, 1]
    return float(x.max() - x.min()), float(y.max() - y.min())


def _fits(xy: FloatArray, length_m: float, width_m: float, slack_m: float) -> bool:
    ex, ey = _span(xy)
    return ex <= length_m + slack_m and ey <= width_m + slack_m


def _one_car(xy: FloatArray, length_m: float, width_m: float, slack_m: float) -> bool:
    """Whether the whole cloud fits one car's footprint: then so does every union of its groups,
    the merge joins them all and nothing is split, so the rule's answer is one cluster."""
    return _fits(xy, length_m, width_m, slack_m)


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
    pts = as_points(points_m, "cluster")
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    seed = _seed_of(rng_or_seed)
    xy = pts[:, :2]
    if _one_car(xy, car_length_m, car_width_m, slack_m):
        return np.zeros(n, dtype=np.int64)
    # Two points link if closer than the larger of their link radii.
    # Link on a 0.25 m grid (cell means) rather than point pairs: a near car's dense
    # side face has hundreds of points on a few dozen cells.
    # One integer per cell, in the order of (column, row) (cells within +-2**20 * 0.25 m of the ego).
    key = np.floor(xy / _GRID_M).astype(np.int64) @ _CELL_KEY
    order, first = _runs(key)
    rank = np.cumsum(first) - 1
    m = int(rank[-1]) + 1
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = rank
    counts = np.bincount(inverse, minlength=m)
    cx = np.bincount(inverse, weights=xy[:, 0], minlength=m) / counts
    cy = np.bincount(inverse, weights=xy[:, 1], minlength=m) / counts
    radius = np.maximum(link_m, 1.5 * np.hypot(cx, cy) * math.radians(azimuth_step_deg))
    comp = _cell_components(cx, cy, radius)[inverse]
    # A stable sort keeps each component's points in ascending order.
    order, first = _runs(comp)
    starts = np.flatnonzero(first)
    edges = [*starts.tolist(), n]
    groups = [order[a:b] for a, b in itertools.pairwise(edges)]
    lo, hi = _group_extents(xy, order, starts)
    max_x, max_y = car_length_m + slack_m, car_width_m + slack_m
    groups, lo, hi = _merge_fitting(groups, lo, hi, max_x, max_y)
    parts: list[IntArray] = []
    for g, g_lo, g_hi in zip(groups, lo, hi, strict=True):
        if g_hi[0] - g_lo[0] <= max_x and g_hi[1] - g_lo[1] <= max_y:  # fits a car
            parts.append(g)
        else:
            parts.extend(_split_oversize(g, xy, car_length_m, car_width_m, slack_m, max_k))
    if len(parts) > len(groups):  # something was split (else no two parts fit together: merged above)
        parts = _merge_fitting(parts, *_extents(parts, xy), max_x, max_y)[0]
    parts.sort(key=lambda g: int(g.min()))
    labels = np.empty(n, dtype=np.int64)
    for c, g in enumerate(parts):
        labels[g] = c
    k = len(parts)
    if k == 1:
        return labels
    # K-means over the whole cloud, started from the groups' means (so n_init = 1 and the
    # result is deterministic); kept only if every cluster still fits a car.
    # (each the mean's own sum and division, without its wrapper's cost)
    init = np.array([np.add.reduce(xy[g], axis=0) / len(g) for g in parts])
    # Lloyd's first assignment step from these means: if it reproduces the groups,
    # the means do not move and K-means has converged on the groups already.
    if np.array_equal(_sq_distances(xy, init).argmin(axis=1), labels):
        return labels
    km_labels = _lloyd_labels(xy, init)
    if km_labels is None:
        km_labels = _kmeans_labels(xy, init, seed)
    members = [np.flatnonzero(km_labels == c) for c in range(k)]
    if all(len(m) and _fits(xy[m], car_length_m, car_width_m, slack_m) for m in members):
        return km_labels
    return labels


_DENSE_CELLS = 160
"""Up to this many cells, :func:`_cell_components` measures all pairs at once (a scan has a few dozen)."""


def _runs(key: IntArray) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """(the stable sort order of ``key`` (n >= 1,), whether each place in it starts a run of equal keys)."""
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    first = np.empty(len(key), dtype=bool)
    first[:1] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=first[1:])
    return order, first


def _cell_components(x: FloatArray, y: FloatArray, radius: FloatArray) -> IntArray:
    """Connected-component label of each of the cells at ``x``, ``y`` (m >= 1,) [m], two cells linked if
    closer than the larger of their two link ``radius`` [m]; numbered as :func:`_components`.

    Few cells: the whole adjacency matrix (:func:`_adjacency`), labelled by
    :func:`_dense_components` (a handful of NumPy calls on it, no list of pairs). Many: a sweep
    along x (:func:`_near_pairs`) for the pairs. The same links either way: a pair within the
    larger radius is within the largest in x, and ``hypot`` is the same either way round.
    """
    m = len(x)
    if m <= _DENSE_CELLS:
        return _dense_components(_adjacency(x, y, radius))
    cells = np.column_stack((x, y))
    pairs = _near_pairs(cells, float(radius.max()))
    if len(pairs):
        d = np.hypot(*(cells[pairs[:, 0]] - cells[pairs[:, 1]]).T)
        pairs = pairs[d <= np.maximum(radius[pairs[:, 0]], radius[pairs[:, 1]])]
    return _components(m, pairs)


_SURE = 1e-9
"""Squared distances this far (relatively) from a squared radius are on the same side of it as the
distances (``hypot``, within an ulp of the true one) are of the radius: squaring and summing
round by a few ulps, some 1e-16 relatively."""


def _adjacency(x: FloatArray, y: FloatArray, radius: FloatArray) -> npt.NDArray[np.bool_]:
    """(m, m): whether ``hypot(dx, dy) <= max(radius_i, radius_j)`` for every pair of the points
    at ``x``, ``y`` [m] (the diagonal true).

    Compared squared (``hypot``, the costly call, is ~5x a product): where the squared distance
    is clearly inside or outside the squared radius (:data:`_SURE`) that is the answer; the few
    pairs near a tie are measured with ``hypot`` itself. So the same matrix as ``hypot``'s.
    """
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    if not radius.min() >= 1e-100:  # (squares that could underflow against the radius)
        return np.hypot(dx, dy) <= np.maximum.outer(radius, radius)
    d2 = dx * dx + dy * dy
    r2 = radius * radius  # max(a, b)^2 = max(a^2, b^2), also rounded
    inner, outer = r2 * (1.0 - _SURE), r2 * (1.0 + _SURE)
    adj = d2 <= np.maximum.outer(inner, inner)
    unsure = (d2 <= np.maximum.outer(outer, outer)) != adj
    if unsure.any():
        i, j = np.nonzero(unsure)
        adj[i, j] = np.hypot(dx[i, j], dy[i, j]) <= np.maximum(radius[i], radius[j])
    return adj


def _dense_components(adj: npt.NDArray[np.bool_]) -> IntArray:
    """:func:`_components` of the nodes linked by the symmetric (m, m) ``adj`` (its diagonal true).

    Every node starts at its lowest neighbour, follows those pointers to their end (pointer
    jumping), then takes the lowest value its neighbours hold, until nothing changes. A value
    only ever falls and is always a node of the component, whose lowest node keeps its own: at
    the end every node holds its component's lowest node.
    """
    m = len(adj)
    nodes = np.arange(m)
    # A pointer goes to a node no higher, so a chain has at most m - 1 steps: this many
    # jumps (each doubling the steps followed) reach its end, with no test between them.
    jumps = (m - 1).bit_length()
    root = adj.argmax(axis=1)  # the first true: the lowest neighbour
    while True:
        for _ in range(jumps):
            root = root[root]
        low = np.where(adj, root, m).min(axis=1)
        if not (low != root).any():
            break
        root = low
    rank = np.cumsum(root == nodes) - 1
    return rank[root]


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
    nodes = np.arange(n)
    root = nodes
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
            if not (jumped != new).any():
                break
            new = jumped
        if not (new != root).any():
            break
        root = new
    # Each node holds its component's lowest node; number the lowest nodes in order.
    rank = np.cumsum(root == nodes) - 1
    return rank[root]


_CLEAR_M2 = 1e-6
"""A point is clearly nearest one centre if the next is farther by more than this [m^2]: far
beyond the rounding of any way of computing the distances (~1e-12 m^2 at 60 m)."""


def _sq_distances(xy: FloatArray, centres: FloatArray) -> FloatArray:
    """Squared distances (n, k) [m^2] of the points ``xy`` (n, 2) to the ``centres`` (k, 2):
    dx^2 + dy^2, one array per axis (fewer, cheaper calls than summing an (n, k, 2) array,
    with the same values)."""
    dx = xy[:, 0, None] - centres[:, 0]
    dy = xy[:, 1, None] - centres[:, 1]
    return dx * dx + dy * dy


def _clear_nearest(xy: FloatArray, centres: FloatArray) -> IntArray | None:
    """Each point's nearest of ``centres`` (k >= 2), or None if a point is not clearly nearer one."""
    d2 = _sq_distances(xy, centres)
    two = np.partition(d2, 1, axis=1)
    if (two[:, 1] - two[:, 0] <= _CLEAR_M2).any():
        return None
    return np.argmin(d2, axis=1)


_KMEANS_TOL = 1e-4
"""scikit-learn's K-means ``tol``: Lloyd stops once the centres move (sum of squares) by at most
this times the data's mean variance per axis."""

_KMEANS_MAX_ITER = 20
"""Lloyd's iterations at most (as :func:`_kmeans_labels` asks scikit-learn for)."""


def _lloyd_labels(xy: FloatArray, init: FloatArray) -> IntArray | None:
    """scikit-learn's K-means labels from ``init`` (:func:`_kmeans_labels`) by its own steps,
    or None where its rounding could decide them.

    scikit-learn's Lloyd: assign every point to its nearest centre, move each centre to its
    points' mean; stop when the assignment repeats (strict convergence) or the centres moved
    by at most the tolerance (then assign once more), or after 20 iterations (likewise). Its
    distances and means round differently from these, by ~1e-12 m^2 at most; so while every
    point is clearly nearest one centre (:data:`_CLEAR_M2`), no cluster is empty (scikit-learn
    would move its centre elsewhere) and no centre shift is near the tolerance, its steps and
    these assign the same. A scan's K-means mostly ends so: this spares its ~7 ms (and
    scikit-learn's import).
    """
    k = len(init)
    tol = float(np.var(xy, axis=0).mean()) * _KMEANS_TOL
    centres, old = init, None
    for _ in range(_KMEANS_MAX_ITER):
        labels = _clear_nearest(xy, centres)
        if labels is None:
            return None
        counts = np.bincount(labels, minlength=k)
        if not counts.all():
            return None
        means = np.column_stack([np.bincount(labels, weights=xy[:, i], minlength=k) / counts for i in (0, 1)])
        shift = float(((means - centres) ** 2).sum())
        centres = means
        if old is not None and np.array_equal(labels, old):
            return labels
        if abs(shift - tol) <= 1e-6 * tol + 1e-12:
            return None
        if shift <= tol:
            break
        old = labels
    return _clear_nearest(xy, centres)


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


def _extents(groups: list[IntArray], xy: FloatArray) -> tuple[list[Pair], list[Pair]]:
    """Each group's lowest and highest (x, y) [m]."""
    if not groups:
        return [], []
    sizes = np.array([len(g) for g in groups], dtype=np.int64)
    return _group_extents(xy, np.concatenate(groups), np.cumsum(sizes) - sizes)


def _group_extents(xy: FloatArray, members: IntArray, starts: IntArray) -> tuple[list[Pair], list[Pair]]:
    """The lowest and highest (x, y) [m] of each group of ``xy``'s points, the groups' point
    indices one group after the other in ``members``, each group from its place in ``starts``.

    Column by column (see :func:`_span`).
    """
    x, y = xy[members, 0], xy[members, 1]
    lo = zip(np.minimum.reduceat(x, starts).tolist(), np.minimum.reduceat(y, starts).tolist(), strict=True)
    hi = zip(np.maximum.reduceat(x, starts).tolist(), np.maximum.reduceat(y, starts).tolist(), strict=True)
    return list(lo), list(hi)


def _merge_fitting(
    groups: list[IntArray], lo: list[Pair], hi: list[Pair], max_x: float, max_y: float
) -> tuple[list[IntArray], list[Pair], list[Pair]]:
    """Merge, nearest pairs first, groups whose union fits one car's footprint (x extent at most
    ``max_x``, y at most ``max_y`` [m]); the groups with their extents ``lo``, ``hi`` (see
    :func:`_extents`), both updated.

    The nearest pair is the one whose union's extents (x plus y) are smallest; of equal ones,
    the first in the order of the groups. A scan has a handful of groups: plain floats.
    """
    groups, lo, hi = list(groups), list(lo), list(hi)
    while len(groups) > 1:
        best, pick = math.inf, None
        n = len(groups)
        for i in range(n - 1):
            (lx, ly), (hx, hy) = lo[i], hi[i]
            for j in range(i + 1, n):
                # max and min written out (the same values, without a call each)
                (lx2, ly2), (hx2, hy2) = lo[j], hi[j]
                ex = (hx2 if hx2 > hx else hx) - (lx2 if lx2 < lx else lx)
                ey = (hy2 if hy2 > hy else hy) - (ly2 if ly2 < ly else ly)
                if ex <= max_x and ey <= max_y and ex + ey < best:
                    best, pick = ex + ey, (i, j)
        if pick is None:
            break
        i, j = pick
        groups[i] = np.concatenate([groups[i], groups[j]])
        lo[i] = (min(lo[i][0], lo[j][0]), min(lo[i][1], lo[j][1]))
        hi[i] = (max(hi[i][0], hi[j][0]), max(hi[i][1], hi[j][1]))
        del groups[j], lo[j], hi[j]
    return groups, lo, hi


def _split_oversize(
    g: IntArray, xy: FloatArray, length_m: float, width_m: float, slack_m: float, max_parts: int
) -> list[IntArray]:
    """Split a group bigger than a car at its widest gap along the oversize axis, recursively.

    Cars queue along the road, so the gap between two of them is the widest empty
    interval of the group's points along x (or y for cars side by side closer
    than the link distance).
    """
    if len(g) < 2 or max_parts <= 1:
        return [g]
    ex, ey = _span(xy[g])
    if ex <= length_m + slack_m and ey <= width_m + slack_m:  # fits a car
        return [g]
    axis = 0 if ex - length_m >= ey - width_m else 1
    order = g[np.argsort(xy[g, axis], kind="stable")]
    gaps = np.diff(xy[order, axis])
    cut = int(np.argmax(gaps)) + 1
    left, right = np.sort(order[:cut]), np.sort(order[cut:])
    return _split_oversize(left, xy, length_m, width_m, slack_m, max_parts - 1) + _split_oversize(
        right, xy, length_m, width_m, slack_m, max_parts - 1
    )


def _face(vs: list[float], low: bool) -> float:
    """Coordinate of the face nearest the ego along one axis: robust extreme of sorted ``vs``."""
    n = len(vs)
    if low:
        q = vs[int(0.05 * (n - 1))]
        return _sorted_median(vs[: bisect.bisect_right(vs, q + 0.25)])
    q = vs[math.ceil(0.95 * (n - 1))]
    return _sorted_median(vs[bisect.bisect_left(vs, q - 0.25) :])


def _sorted_median(vs: list[float]) -> float:
    """``np.median`` of a sorted list, read off its middle (the mean of the middle two, as NumPy's)."""
    n = len(vs)
    if n % 2:
        return vs[n // 2]
    return (vs[n // 2 - 1] + vs[n // 2]) / 2


def car_centre(
    points_xy_m: npt.ArrayLike, *, car_length_m: float | None = None, car_width_m: float | None = None
) -> tuple[float, float]:
    """The centre (x, y) [m] of a car whose visible faces produced ``points_xy_m`` (see module docstring)."""
    car_length_m, car_width_m = car_size_m(car_length_m, car_width_m)
    xy = as_points(points_xy_m, "car_centre")[:, :2]
    if len(xy) == 0:
        raise UserError("a car cluster needs at least one point", where="car_centre")
    return _centre(xy, car_length_m, car_width_m)


def _centre(xy: FloatArray, car_length_m: float, car_width_m: float) -> tuple[float, float]:
    """:func:`car_centre` of (n >= 1, 2+) points, unchecked."""
    x_m = _centre_sorted(np.sort(xy[:, 0]).tolist(), car_length_m)
    return x_m, _centre_sorted(np.sort(xy[:, 1]).tolist(), car_width_m)


def _centre_sorted(vs: list[float], size_m: float) -> float:
    """The centre along one axis of a car of that ``size_m`` [m] whose points' coordinates on
    that axis are ``vs``, sorted (n >= 1) [m]: the rule of the module docstring.

    Plain floats: a cluster has tens of points, where sorting a list and bisecting it cost less
    than NumPy's calls (the same values: sorting and indexing do no arithmetic).
    """
    n = len(vs)
    if vs[int(0.02 * (n - 1))] > 0.0:
        return _face(vs, low=True) + size_m / 2
    if vs[math.ceil(0.98 * (n - 1))] < 0.0:
        return _face(vs, low=False) - size_m / 2
    return (vs[0] + vs[-1]) / 2


def _sorted_coordinates(pts: FloatArray, labels: IntArray, min_points: int) -> list[tuple[list[float], list[float]]]:
    """Each cluster's x and its y, each sorted, of the clusters of at least ``min_points`` points,
    in the order of their labels (labels 0..k-1 of the (n >= 1, 2+) ``pts``)."""
    counts = np.bincount(labels)
    if len(counts) == 1:
        return [(np.sort(pts[:, 0]).tolist(), np.sort(pts[:, 1]).tolist())] if counts[0] >= min_points else []
    # The clusters' points one cluster after the other, x and y as rows: a slice per cluster.
    by_cluster = pts[np.argsort(labels, kind="stable"), :2].T.copy()
    out = []
    for a, b in itertools.pairwise([0, *np.cumsum(counts).tolist()]):
        if b - a >= min_points:
            xs, ys = np.sort(by_cluster[:, a:b], axis=1).tolist()
            out.append((xs, ys))
    return out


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
    pts = as_points(points_m, "cluster")
    labels = cluster_labels(
        pts,
        rng_or_seed,
        link_m=link_m,
        azimuth_step_deg=azimuth_step_deg,
        car_length_m=car_length_m,
        car_width_m=car_width_m,
    )
    if not len(labels):
        return np.zeros((0, 2))
    centres = sorted(
        (_centre_sorted(xs, car_length_m), _centre_sorted(ys, car_width_m))
        for xs, ys in _sorted_coordinates(pts, labels, min_points)
    )  # by x, then y
    if not centres:
        return np.zeros((0, 2))
    return np.array(centres, dtype=np.float64)
