"""Lidar clusters -> car centres: k from car-sized groups, K-means, centres from the visible faces.

Point clouds come from the analytic box ray cast of ``test_perception_synth`` (no simulator).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_perception_synth import lidar_scan

from ego_sim.errors import UserError
from ego_sim.perception import clusters
from ego_sim.perception.points import filter_points
from ego_sim.types import LidarSpec

SPEC = LidarSpec()


def _scan(cars: list[tuple[float, float]], seed: int = 0) -> np.ndarray:
    return lidar_scan(SPEC, np.array(cars, dtype=float).reshape(-1, 2), np.random.default_rng(seed))


def _match(got: np.ndarray, want: list[tuple[float, float]], tol_m: float) -> None:
    assert got.shape == (len(want), 2), f"found {len(got)} cars, expected {len(want)}: {got.round(2).tolist()}"
    for w in want:
        d = np.hypot(*(got - np.array(w)).T)
        assert d.min() <= tol_m, f"no centre within {tol_m} m of {w}: {got.round(2).tolist()}"


def test_car_centre_from_visible_faces_hand_worked() -> None:
    ys = np.linspace(-0.9, 0.9, 10)
    rear = np.column_stack([np.full(10, 10.0), ys])  # rear face of a car ahead
    assert clusters.car_centre(rear) == pytest.approx((12.25, 0.0))
    front = np.column_stack([np.full(10, -10.0), ys])  # front face of a car behind
    assert clusters.car_centre(front) == pytest.approx((-12.25, 0.0))
    side = np.column_stack([np.linspace(-2.25, 2.25, 20), np.full(20, 2.3)])  # right side of a car on the left
    assert clusters.car_centre(side) == pytest.approx((0.0, 3.2))
    corner = np.vstack([np.column_stack([np.full(6, 15.75), np.linspace(2.3, 4.1, 6)]), [[16.5, 2.3], [17.2, 2.3]]])
    assert clusters.car_centre(corner) == pytest.approx((18.0, 3.2))
    with pytest.raises(UserError):
        clusters.car_centre(np.zeros((0, 2)))


CONFIGS: list[list[tuple[float, float]]] = [
    [],
    [(18.0, 0.0)],
    [(18.0, 0.0), (18.0, 3.2), (0.0, 3.2), (-13.0, 3.2)],  # the paper's regions N, NW, W, SW
    [(10.0, 0.0), (10.0, 3.2)],  # side by side, 3.2 m apart
    [(6.0, -3.2), (6.0, 0.0), (6.0, 3.2)],  # three abreast
    [(25.0, 0.0), (25.0, 3.2), (25.0, -3.2), (-15.0, 3.2), (-15.0, -3.2), (0.0, -3.2)],  # six cars
    [(-2.5, 3.2), (2.8, 3.2)],  # queued beside the ego, 0.8 m apart: one linked group, split
    [(22.0, 3.2)],  # far and sparse: its faces fall apart into several groups, merged
    [(8.0, 1.6)],  # straddling the lane line
    [(-8.0, -3.2), (-3.0, -3.2)],
]


@pytest.mark.parametrize("cars", CONFIGS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cluster_finds_every_car_centre(cars: list[tuple[float, float]], seed: int) -> None:
    kept = filter_points(_scan(cars, seed))
    centres = clusters.cluster(kept, seed)
    _match(centres, cars, tol_m=0.3)


@pytest.mark.parametrize("cars", CONFIGS[1:])
def test_cluster_centres_are_car_centre_of_each_label(cars: list[tuple[float, float]]) -> None:
    """The centres read off one sort by label are, bit for bit, car_centre of each cluster's points."""
    kept = filter_points(_scan(cars, 4))
    labels = clusters.cluster_labels(kept, 4)
    want = sorted(clusters.car_centre(kept[labels == c]) for c in range(labels.max() + 1) if (labels == c).sum() >= 3)
    assert [tuple(c) for c in clusters.cluster(kept, 4).tolist()] == want


def test_far_car_side_face_is_split_before_merging() -> None:
    """A far car's grazing side face has hits more than the link distance apart: the merge rule rejoins them."""
    kept = filter_points(_scan([(22.0, 3.2)]))
    xy = kept[:, :2]
    order = np.argsort(xy[:, 0])
    assert np.diff(xy[order, 0]).max() > 1.0  # raw gaps larger than the link distance
    assert len(np.unique(clusters.cluster_labels(kept, 0))) == 1


def test_cluster_is_deterministic_for_a_seed() -> None:
    kept = filter_points(_scan(CONFIGS[5], 4))
    a = clusters.cluster_labels(kept, 123)
    b = clusters.cluster_labels(kept, 123)
    np.testing.assert_array_equal(a, b)
    g1 = clusters.cluster(kept, np.random.default_rng(9))
    g2 = clusters.cluster(kept, np.random.default_rng(9))
    np.testing.assert_array_equal(g1, g2)
    assert clusters.cluster(np.zeros((0, 3)), 0).shape == (0, 2)


def test_kmeans_refines_groups_deterministically() -> None:
    """A long face and a short one 1.2 m beyond it: Lloyd's first step moves points, so scikit-learn runs."""
    rng = np.random.default_rng(0)
    long_face = np.column_stack([np.linspace(10.0, 14.4, 40), rng.normal(0.0, 0.02, 40)])
    short_face = np.column_stack([np.linspace(15.6, 15.8, 10), np.zeros(10)])
    pts = np.vstack([long_face, short_face])
    labels = [clusters.cluster_labels(pts, seed) for seed in (0, 0, 5)]
    np.testing.assert_array_equal(labels[0], labels[1])
    np.testing.assert_array_equal(labels[0], labels[2])  # the start is the groups' means, not random
    counts = np.bincount(labels[0])
    assert len(counts) == 2
    assert counts.tolist() != [40, 10]  # K-means moved the boundary off the gap (both parts still fit a car)


def test_cluster_ignores_stray_points() -> None:
    kept = np.array([[12.0, -3.0, 0.8], [30.0, 8.0, 1.0]])
    assert clusters.cluster(kept, 0).shape == (0, 2)


def test_near_pairs_holds_every_pair_within_reach() -> None:
    rng = np.random.default_rng(3)
    xy = rng.normal(0.0, 8.0, size=(150, 2))
    pairs = clusters._near_pairs(xy, 1.5)
    found = {tuple(sorted(p)) for p in pairs.tolist()}
    assert len(found) == len(pairs)  # each pair once
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    close = {(i, j) for i, j in zip(*np.nonzero(d <= 1.5), strict=True) if i < j}
    assert close
    assert close <= found
    assert all(abs(xy[i, 0] - xy[j, 0]) <= 1.5 + 1e-9 for i, j in found)


def test_cell_components_dense_and_swept_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole adjacency matrix (few cells) and the sweep along x (many) give the same components,
    those of the pairs within the larger radius."""
    rng = np.random.default_rng(7)
    for scale_m in (3.0, 6.0, 12.0):  # from one big component to many small ones
        cells = rng.normal(0.0, scale_m, size=(120, 2))
        radius = np.maximum(1.0, 1.5 * np.hypot(cells[:, 0], cells[:, 1]) * np.radians(1.0))
        dense = clusters._cell_components(cells[:, 0], cells[:, 1], radius)
        with monkeypatch.context() as mp:
            mp.setattr(clusters, "_DENSE_CELLS", 0)
            swept = clusters._cell_components(cells[:, 0], cells[:, 1], radius)
        d = np.hypot(cells[:, None, 0] - cells[None, :, 0], cells[:, None, 1] - cells[None, :, 1])
        i, j = np.nonzero(d <= np.maximum.outer(radius, radius))
        by_pairs = clusters._components(len(cells), np.column_stack((i[i < j], j[i < j])))
        assert 1 < by_pairs.max() + 1 < len(cells)
        assert dense.tolist() == swept.tolist() == by_pairs.tolist()


def test_adjacency_is_hypots_at_ties() -> None:
    """Cells exactly a radius apart (and 3-4-5 triangles, whose squares round apart from hypot):
    linked as hypot decides."""
    rng = np.random.default_rng(11)
    base = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.6, 0.8], [1.2, 1.6], [3.0, 4.0], [3.6, 4.8], [5.0, 0.5]])
    cells = np.vstack([base, base * 0.3 + 10.0, rng.normal(0.0, 2.0, size=(40, 2))])
    for radius in (np.ones(len(cells)), np.full(len(cells), 0.3), rng.uniform(0.3, 1.2, len(cells))):
        x, y = cells[:, 0], cells[:, 1]
        want = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :]) <= np.maximum.outer(radius, radius)
        assert np.array_equal(clusters._adjacency(x, y, radius), want)
    # hypot puts this pair exactly a radius apart; its squares alone would not link it.
    x, y, r = np.array([0.0, 0.8319432152802452]), np.array([0.0, 0.7938250928877602]), np.full(2, 1.1499077317546367)
    assert x[1] ** 2 + y[1] ** 2 > r[0] ** 2
    assert clusters._adjacency(x, y, r).all()


def test_components_numbered_by_lowest_node() -> None:
    # 0-3-5, 1-4, 2 alone: numbered in the order of each component's lowest node.
    labels = clusters._components(6, np.array([[3, 5], [0, 3], [4, 1]]))
    assert labels.tolist() == [0, 1, 2, 0, 1, 0]
    assert clusters._components(3, np.zeros((0, 2), dtype=np.int64)).tolist() == [0, 1, 2]
    # The same graph as a matrix (a chain 5-3-0 whose pointers need jumping).
    adj = np.eye(6, dtype=bool)
    for p, q in ((3, 5), (0, 3), (4, 1)):
        adj[p, q] = adj[q, p] = True
    assert clusters._dense_components(adj).tolist() == [0, 1, 2, 0, 1, 0]


def test_runs_of_equal_keys() -> None:
    key = np.random.default_rng(2).integers(-5, 5, size=40)
    order, first = clusters._runs(key)
    starts = np.flatnonzero(first)
    keys, index, counts = np.unique(key, return_index=True, return_counts=True)
    assert key[order][starts].tolist() == keys.tolist()
    assert np.diff(starts, append=len(key)).tolist() == counts.tolist()
    assert order[starts].tolist() == index.tolist()  # stable: each run starts at its key's first point


@pytest.mark.parametrize("car", [(22.0, 3.2), (0.0, 3.2), (-13.0, -3.2), (8.0, 0.0)])
def test_one_car_shortcut_gives_the_rules_answer(car: tuple[float, float], monkeypatch: pytest.MonkeyPatch) -> None:
    """A cloud that fits one car is one cluster straight away: what linking, merging and splitting give."""
    kept = filter_points(_scan([car], 1))
    quick = clusters.cluster_labels(kept, 0)
    monkeypatch.setattr(clusters, "_one_car", lambda *_: False)
    np.testing.assert_array_equal(clusters.cluster_labels(kept, 0), quick)
    assert quick.tolist() == [0] * len(kept)


def test_far_car_side_face_rejoined_next_to_another_car() -> None:
    """With a second car in the scan (no one-car shortcut) the merge rule still rejoins the far car's face."""
    kept = filter_points(_scan([(22.0, 3.2), (-12.0, 0.0)]))
    labels = clusters.cluster_labels(kept, 0)
    far = kept[:, 0] > 10.0
    assert len(np.unique(labels)) == 2
    assert len(np.unique(labels[far])) == 1


def _blobs(seed: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Points around ``k`` centres 3.5 m apart in x (overlapping clouds), and a start a metre off each."""
    rng = np.random.default_rng(seed)
    centres = np.column_stack([np.arange(k) * 3.5 - 10.0, rng.choice([-3.2, 0.0, 3.2], k)])
    xy = np.vstack([c + rng.normal(0.0, 1.5, size=(60, 2)) for c in centres])
    return xy, centres + rng.normal(0.0, 1.0, size=centres.shape)


@pytest.mark.parametrize(("seed", "k"), [(0, 2), (1, 3), (2, 4), (3, 4), (4, 5)])
def test_lloyd_steps_give_scikit_learns_labels(seed: int, k: int) -> None:
    """Lloyd's steps here end where scikit-learn's K-means (the reference) ends, from the same start."""
    xy, init = _blobs(seed, k)
    ours = clusters._lloyd_labels(xy, init)
    assert ours is not None
    reference = clusters._kmeans_labels(xy, init, 0)
    np.testing.assert_array_equal(ours, reference)
    assert not np.array_equal(ours, clusters._clear_nearest(xy, init))  # Lloyd moved some points


def test_lloyd_steps_defer_a_tie_to_scikit_learn() -> None:
    """A point halfway between two centres: rounding decides it, so no labels here."""
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    assert clusters._lloyd_labels(xy, np.array([[0.5, 0.0], [3.5, 0.0]])) is None
    assert clusters._lloyd_labels(xy, np.array([[0.0, 0.0], [3.0, 0.0]])) is not None
