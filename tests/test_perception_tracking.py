"""Kalman tracks of car centres: velocities, ego-motion compensation, birth and death, association.

Point clouds come from the analytic box ray cast of ``test_perception_synth`` (no simulator).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_perception_synth import lidar_scan

from ego_sim.errors import UserError
from ego_sim.perception import tracking
from ego_sim.perception.clusters import cluster
from ego_sim.perception.points import filter_points
from ego_sim.types import LidarSpec

SPEC = LidarSpec()


def _run_tracker(
    start: tuple[float, float],
    vrel: tuple[float, float],
    *,
    ego_v0: float = 8.0,
    ego_acc: float = 0.0,
    seed: int = 0,
    duration_s: float = 3.0,
    azimuth_step_deg: float | None = None,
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
        tracks = tr.update(cluster(filter_points(pts), seed), t, ego_speed_mps=v_e, azimuth_step_deg=azimuth_step_deg)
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


def test_measurement_noise_grows_across_the_line_of_sight_with_the_beam_spacing() -> None:
    """A centre 30 m straight behind: along the line of sight (x) the range noise only; across
    it (y) also the 1 deg beams' spacing there (0.52 m), uniform: variance spacing^2 / 12."""
    tr = tracking.Tracker(0.1, meas_std_m=0.15)
    xx, xy, yy = tr.measurement_cov(-30.0, 0.0, 1.0)
    assert (xx, xy) == (0.15**2, 0.0)
    assert yy == pytest.approx(0.15**2 + (30.0 * math.radians(1.0)) ** 2 / 12, rel=1e-12)
    # The same car at a bearing of 90 deg: the roles swap; at 45 deg the axes correlate.
    assert tr.measurement_cov(0.0, 30.0, 1.0) == pytest.approx((yy, 0.0, xx), rel=1e-12)
    assert tr.measurement_cov(-30.0, 30.0, 1.0)[1] > 0
    assert tr.measurement_cov(-30.0, 0.0, None) == (0.15**2, 0.0, 0.15**2)


def test_far_car_seen_end_on_drifting_sideways_gets_a_steadier_lateral_velocity() -> None:
    """A car 35 m behind, nearly on the ego's axis, drifting 0.2 m/s sideways: its face's ends
    jump from beam to beam, 0.6 m apart. Weighting the lateral centre by that spacing (the
    lidar's azimuth step given) cuts the lateral velocity error by over a tenth; the
    longitudinal one stays as it was."""
    rms = {}
    for step in (None, 1.0):
        e = np.vstack(
            [
                _run_tracker((-35.0, -0.3), (1.0, 0.2), ego_v0=15.0, seed=s, duration_s=4.0, azimuth_step_deg=step)[0]
                for s in range(4)
            ]
        )
        e = e[e[:, 4] >= 1.0 - 1e-9]
        assert len(e) >= 4 * 29
        rms[step] = (math.sqrt(float(np.mean(e[:, 0] ** 2))), math.sqrt(float(np.mean(e[:, 1] ** 2))))
    assert rms[1.0][1] < 0.9 * rms[None][1]
    assert rms[1.0][0] < 1.02 * rms[None][0]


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
        tracks = tr.update(cluster(filter_points(lidar_scan(SPEC, rel[None], rng)), 0), k * 0.1, v_e, w_e)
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


@pytest.mark.parametrize("yaw_rate_radps", [0.0, 0.3, -1.2])
def test_cv_filter_matches_filterpy(yaw_rate_radps: float) -> None:
    """filterpy (the field's Kalman library) is the reference: the tracker's float filter, driven
    through 60 noisy predict/update cycles with the ego turning and moving, gives filterpy's state
    and covariance to 1e-12 (with some scans missed: predictions in a row)."""
    from filterpy.kalman import KalmanFilter as Reference

    rng = np.random.default_rng(3)
    dt, q1, r = 0.1, 1.0, 0.15**2
    c, s = np.cos(-yaw_rate_radps * dt), np.sin(-yaw_rate_radps * dt)
    rot = np.array([[c, -s], [s, c]])
    f = np.block([[rot, rot * dt], [np.zeros((2, 2)), rot]])
    q_pos, q_cross, q_vel = dt**4 / 4 * q1, dt**3 / 2 * q1, dt**2 * q1
    q = np.block([[np.eye(2) * q_pos, np.eye(2) * q_cross], [np.eye(2) * q_cross, np.eye(2) * q_vel]])
    ux, uy = -(c * 1.5), -(s * 1.5)  # the ego's 15 m/s over 0.1 s
    # A measurement covariance with unequal, correlated axes (a car at a bearing, far away).
    rxx, rxy, ryy = r, 0.012, 2.0 * r
    ours = tracking.CVFilter(10.0, 1.5, 15.0, 0.0, r, 16.0)
    ref = Reference(dim_x=4, dim_z=2)
    ref.x, ref.P, ref.F, ref.Q = ours.x, ours.P, f, q
    ref.H, ref.R = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]), np.array([[rxx, rxy], [rxy, ryy]])
    for step in range(60):
        ours.predict(c, s, dt, q_pos, q_cross, q_vel, ux, uy)
        ref.predict()
        ref.x[:2] += (ux, uy)
        if step % 7 != 3:
            z = ref.x[:2] + rng.normal(0.0, 0.15, 2)
            ours.update(float(z[0]), float(z[1]), rxx, rxy, ryy)
            ref.update(z)
        np.testing.assert_allclose(ours.x, ref.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ours.P, ref.P, rtol=1e-12, atol=1e-12)
    assert ours.P[0, 0] < 0.5 * r  # the measurements did correct it
