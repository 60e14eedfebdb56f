"""Lidar vehicle perception: ground/ego filter, K-means clusters -> car centres, Kalman tracks.

Point clouds come from the analytic box ray cast of ``test_perception_synth`` (no simulator).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_perception_synth import lidar_scan

from ego_sim.errors import UserError
from ego_sim.perception import tracking
from ego_sim.types import LidarSpec

SPEC = LidarSpec()


def _scan(cars: list[tuple[float, float]], seed: int = 0) -> np.ndarray:
    return lidar_scan(SPEC, np.array(cars, dtype=float).reshape(-1, 2), np.random.default_rng(seed))


def _match(got: np.ndarray, want: list[tuple[float, float]], tol_m: float) -> None:
    assert got.shape == (len(want), 2), f"found {len(got)} cars, expected {len(want)}: {got.round(2).tolist()}"
    for w in want:
        d = np.hypot(*(got - np.array(w)).T)
        assert d.min() <= tol_m, f"no centre within {tol_m} m of {w}: {got.round(2).tolist()}"


# --------------------------------------------------------------------------- filtering


def test_filter_drops_ground_and_ego_body() -> None:
    pts = _scan([])
    assert len(pts) > 2000  # road and roof hits
    assert np.any(np.abs(pts[:, 2]) < 0.3)
    roof = (np.abs(pts[:, 0]) < 2.25) & (np.abs(pts[:, 1]) < 0.9) & (pts[:, 2] > 1.2)
    assert roof.sum() > 50  # the lidar sees the ego's own roof
    assert len(tracking.filter_points(pts)) == 0


def test_filter_keeps_only_car_points() -> None:
    cars = [(18.0, 0.0), (0.0, 3.2), (-13.0, 3.2)]
    kept = tracking.filter_points(_scan(cars))
    assert len(kept) > 100
    inside = np.zeros(len(kept), dtype=bool)
    for cx, cy in cars:
        inside |= (np.abs(kept[:, 0] - cx) <= 2.25 + 0.35) & (np.abs(kept[:, 1] - cy) <= 0.9 + 0.35)
    assert inside.all()


def test_filter_options_and_bad_input() -> None:
    pts = np.array([[5.0, 0.0, 0.2], [5.0, 0.0, 0.5], [1.0, 0.0, 1.6], [70.0, 0.0, 1.0], [5.0, 0.0, 3.5]])
    assert tracking.filter_points(pts).tolist() == [[5.0, 0.0, 0.5]]
    assert len(tracking.filter_points(pts, ground_z_m=0.1, ego_box=tracking.EgoBox(0, 0, 0, 0, 0))) == 3
    assert tracking.filter_points(np.zeros((0, 3))).shape == (0, 3)
    with pytest.raises(UserError):
        tracking.filter_points(np.zeros((4, 2)))


# --------------------------------------------------------------------------- centres and clusters


def test_car_centre_from_visible_faces_hand_worked() -> None:
    ys = np.linspace(-0.9, 0.9, 10)
    rear = np.column_stack([np.full(10, 10.0), ys])  # rear face of a car ahead
    assert tracking.car_centre(rear) == pytest.approx((12.25, 0.0))
    front = np.column_stack([np.full(10, -10.0), ys])  # front face of a car behind
    assert tracking.car_centre(front) == pytest.approx((-12.25, 0.0))
    side = np.column_stack([np.linspace(-2.25, 2.25, 20), np.full(20, 2.3)])  # right side of a car on the left
    assert tracking.car_centre(side) == pytest.approx((0.0, 3.2))
    corner = np.vstack([np.column_stack([np.full(6, 15.75), np.linspace(2.3, 4.1, 6)]), [[16.5, 2.3], [17.2, 2.3]]])
    assert tracking.car_centre(corner) == pytest.approx((18.0, 3.2))
    with pytest.raises(UserError):
        tracking.car_centre(np.zeros((0, 2)))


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
    kept = tracking.filter_points(_scan(cars, seed))
    centres = tracking.cluster(kept, seed)
    _match(centres, cars, tol_m=0.3)


def test_far_car_side_face_is_split_before_merging() -> None:
    """A far car's grazing side face has hits more than the link distance apart: the merge rule rejoins them."""
    kept = tracking.filter_points(_scan([(22.0, 3.2)]))
    xy = kept[:, :2]
    order = np.argsort(xy[:, 0])
    assert np.diff(xy[order, 0]).max() > 1.0  # raw gaps larger than the link distance
    assert len(np.unique(tracking.cluster_labels(kept, 0))) == 1


def test_cluster_is_deterministic_for_a_seed() -> None:
    kept = tracking.filter_points(_scan(CONFIGS[5], 4))
    a = tracking.cluster_labels(kept, 123)
    b = tracking.cluster_labels(kept, 123)
    np.testing.assert_array_equal(a, b)
    g1 = tracking.cluster(kept, np.random.default_rng(9))
    g2 = tracking.cluster(kept, np.random.default_rng(9))
    np.testing.assert_array_equal(g1, g2)
    assert tracking.cluster(np.zeros((0, 3)), 0).shape == (0, 2)


def test_kmeans_refines_groups_deterministically() -> None:
    """A long face and a short one 1.2 m beyond it: Lloyd's first step moves points, so scikit-learn runs."""
    rng = np.random.default_rng(0)
    long_face = np.column_stack([np.linspace(10.0, 14.4, 40), rng.normal(0.0, 0.02, 40)])
    short_face = np.column_stack([np.linspace(15.6, 15.8, 10), np.zeros(10)])
    pts = np.vstack([long_face, short_face])
    labels = [tracking.cluster_labels(pts, seed) for seed in (0, 0, 5)]
    np.testing.assert_array_equal(labels[0], labels[1])
    np.testing.assert_array_equal(labels[0], labels[2])  # the start is the groups' means, not random
    counts = np.bincount(labels[0])
    assert len(counts) == 2
    assert counts.tolist() != [40, 10]  # K-means moved the boundary off the gap (both parts still fit a car)


def test_cluster_ignores_stray_points() -> None:
    kept = np.array([[12.0, -3.0, 0.8], [30.0, 8.0, 1.0]])
    assert tracking.cluster(kept, 0).shape == (0, 2)


# --------------------------------------------------------------------------- tracking


def _run_tracker(
    start: tuple[float, float],
    vrel: tuple[float, float],
    *,
    ego_v0: float = 8.0,
    ego_acc: float = 0.0,
    seed: int = 0,
    duration_s: float = 3.0,
) -> tuple[np.ndarray, tracking.Tracker]:
    """Track one car whose ground velocity is the ego's initial velocity + ``vrel``; ego accelerates.

    Returns rows (vx_err, vy_err, x_err, y_err, age) for every confirmed track sample.
    """
    rng = np.random.default_rng(seed)
    tr = tracking.Tracker(0.1)
    pos = np.array(start, dtype=float)
    v_car = np.array([ego_v0 + vrel[0], vrel[1]])
    v_e = ego_v0
    rows = []
    for k in range(round(duration_s * 10) + 1):
        t = k * 0.1
        pts = lidar_scan(SPEC, pos[None, :], rng)
        tracks = tr.update(tracking.cluster(tracking.filter_points(pts), seed), t, ego_speed_mps=v_e)
        for trk in tracks:
            rows.append(
                (trk.vx_mps - (v_car[0] - v_e), trk.vy_mps - v_car[1], trk.x_m - pos[0], trk.y_m - pos[1], trk.age_s)
            )
        v_next = v_e + ego_acc * 0.1
        pos = pos + v_car * 0.1 - np.array([(v_e + v_next) / 2 * 0.1, 0.0])
        v_e = v_next
    return np.array(rows), tr


@pytest.mark.parametrize(
    ("start", "vrel", "ego_acc"),
    [
        ((18.0, 0.0), (-3.0, 0.0), 0.0),  # slower car ahead (N)
        ((18.0, 3.2), (-3.0, 0.0), 0.0),  # NW
        ((0.0, 3.2), (1.0, 0.0), 0.0),  # W, passing the ego
        ((-13.0, 3.2), (2.0, 0.0), 0.0),  # SW, catching up
        ((10.0, 0.0), (0.0, 0.0), -2.0),  # the ego brakes behind a car
        ((25.0, -3.2), (-5.0, 0.0), 1.0),
        ((12.0, 0.0), (-2.0, 0.6), 0.0),  # a car changing lanes
    ],
)
def test_velocity_after_one_second_is_within_target(
    start: tuple[float, float], vrel: tuple[float, float], ego_acc: float
) -> None:
    """Issue 4: velocity RMS error of tracked cars after 1 s of tracking < 0.3 m/s (0.1 m noise, 10 Hz)."""
    errs = []
    for seed in range(3):
        rows, _ = _run_tracker(start, vrel, ego_acc=ego_acc, seed=seed)
        errs.append(rows[rows[:, 4] >= 1.0 - 1e-9])
    e = np.vstack(errs)
    assert len(e) >= 3 * 19
    rms = math.sqrt(float(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))
    assert rms < 0.3
    assert np.abs(e[:, 2:4]).max() < 0.35  # centre, not the visible face


def test_yaw_compensation_keeps_a_parked_car_still() -> None:
    """A car standing on the road while the ego drives and turns: its ground velocity stays ~0."""
    rng = np.random.default_rng(5)
    tr = tracking.Tracker(0.1)
    ego = np.array([0.0, 0.0, 0.0])  # world x, y, yaw
    car_world = np.array([30.0, 3.0])
    v_e, w_e = 6.0, 0.08
    for k in range(31):
        c, s = math.cos(ego[2]), math.sin(ego[2])
        d = car_world - ego[:2]
        rel = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        tracks = tr.update(
            tracking.cluster(tracking.filter_points(lidar_scan(SPEC, rel[None], rng)), 0), k * 0.1, v_e, w_e
        )
        # Kinematics over the next 0.1 s (exact arc).
        ego = ego + np.array(
            [v_e * 0.1 * math.cos(ego[2] + w_e * 0.05), v_e * 0.1 * math.sin(ego[2] + w_e * 0.05), w_e * 0.1]
        )
    assert len(tracks) == 1
    # Relative velocity of a parked car = minus the ego's velocity; absolute ~ 0.
    assert tracks[0].vx_mps + v_e == pytest.approx(0.0, abs=0.3)
    assert tracks[0].vy_mps == pytest.approx(0.0, abs=0.3)


def test_track_birth_confirmation_and_death() -> None:
    tr = tracking.Tracker(0.1, confirm_hits=2, max_misses=3)
    assert tr.update(np.array([[10.0, 0.0]]), 0.0) == []  # tentative
    confirmed = tr.update(np.array([[10.0, 0.0]]), 0.1)
    assert [t.id for t in confirmed] == [0]
    assert confirmed[0].age_s == pytest.approx(0.1)
    # A stray one-scan detection never shows, and dies at its first miss.
    assert [t.id for t in tr.update(np.array([[10.0, 0.0], [-5.0, 3.0]]), 0.2)] == [0]
    for k, t in enumerate((0.3, 0.4)):
        assert [tt.id for tt in tr.update(np.zeros((0, 2)), t)] == [0], k  # coasting
    assert tr.update(np.zeros((0, 2)), 0.5) == []  # third miss in a row: dropped
    # A new car gets a new id.
    tr.update(np.array([[20.0, 0.0]]), 0.6)
    assert [t.id for t in tr.update(np.array([[20.0, 0.0]]), 0.7)] == [2]


def test_association_keeps_identities_of_cars_side_by_side() -> None:
    tr = tracking.Tracker(0.1)
    ids = set()
    for k in range(20):
        x = 15.0 - 0.3 * k
        tracks = tr.update(np.array([[x, 3.2], [x + 0.5, 0.0]]), k * 0.1, ego_speed_mps=5.0)
        if k >= 1:
            ids.add(tuple(sorted((t.id, round(t.y_m)) for t in tracks)))
    assert ids == {((0, 3), (1, 0))}


def test_tracker_rejects_bad_input() -> None:
    with pytest.raises(UserError):
        tracking.Tracker(0.0)
    tr = tracking.Tracker(0.1)
    tr.update(np.zeros((0, 2)), 1.0)
    with pytest.raises(UserError, match="backwards"):
        tr.update(np.zeros((0, 2)), 0.5)


# --------------------------------------------------------------------------- building blocks


@pytest.mark.parametrize("shape", [(1, 1), (3, 3), (2, 5), (5, 2), (6, 6)])
def test_min_cost_matching_is_the_cheapest_matching(shape: tuple[int, int]) -> None:
    import itertools

    rng = np.random.default_rng(sum(shape))
    for _ in range(50):
        cost = rng.random(shape) * 20.0
        got = tracking.min_cost_matching(cost)
        n, m = shape
        assert len(got) == min(n, m)
        assert [r for r, _ in got] == sorted({r for r, _ in got})
        assert len({c for _, c in got}) == len(got)
        if n <= m:
            best = min(sum(cost[r, c] for r, c in enumerate(cols)) for cols in itertools.permutations(range(m), n))
        else:
            best = min(sum(cost[r, c] for c, r in enumerate(rows)) for rows in itertools.permutations(range(n), m))
        assert sum(cost[r, c] for r, c in got) == pytest.approx(best, rel=1e-12)


def test_min_cost_matching_prefers_the_cheap_pairs_not_the_first() -> None:
    # Greedy by row would give row 0 column 0 (cost 1) and row 1 column 1 (cost 10): total 11.
    cost = np.array([[1.0, 2.0], [2.0, 10.0]])
    assert tracking.min_cost_matching(cost) == [(0, 1), (1, 0)]


def test_near_pairs_holds_every_pair_within_reach() -> None:
    rng = np.random.default_rng(3)
    xy = rng.normal(0.0, 8.0, size=(150, 2))
    pairs = tracking._near_pairs(xy, 1.5)
    found = {tuple(sorted(p)) for p in pairs.tolist()}
    assert len(found) == len(pairs)  # each pair once
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    close = {(i, j) for i, j in zip(*np.nonzero(d <= 1.5), strict=True) if i < j}
    assert close
    assert close <= found
    assert all(abs(xy[i, 0] - xy[j, 0]) <= 1.5 + 1e-9 for i, j in found)


def test_kalman_filter_matches_filterpy_bit_for_bit() -> None:
    """filterpy (the field's Kalman library) is the reference: the same constant-velocity
    filter driven through 50 noisy predict/update cycles gives the same state and covariance."""
    from filterpy.kalman import KalmanFilter as Reference

    rng = np.random.default_rng(3)
    dt = 0.1
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    q = np.diag([0.01, 0.01, 0.1, 0.1])
    h = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    r = np.eye(2) * 0.15**2
    x0, p0 = np.array([10.0, 1.5, 2.0, 0.0]), np.diag([0.0225, 0.0225, 16.0, 16.0])
    ours = tracking.KalmanFilter(x0.copy(), p0.copy())
    ref = Reference(dim_x=4, dim_z=2)
    ref.x, ref.P, ref.F, ref.Q, ref.H, ref.R = x0.copy(), p0.copy(), f, q, h, r
    for _ in range(50):
        z = ref.x[:2] + rng.normal(0.0, 0.15, 2)
        ours.predict(f, q)
        ref.predict()
        ours.update(z, h, r)
        ref.update(z)
        np.testing.assert_array_equal(ours.x, ref.x)
        np.testing.assert_array_equal(ours.P, ref.P)
