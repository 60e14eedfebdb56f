"""Car centres -> constant-velocity Kalman tracks (the paper's Sect. 4.2, third step).

:class:`Tracker` keeps one constant-velocity Kalman filter (:class:`KalmanFilter`)
per car, associated frame to frame. The centres come from
:func:`ego_sim.perception.clusters.cluster`, in the ego frame of ``ego_sim.types``:
x forward, y left, origin at the ego's footprint centre [m].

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

Association: the Hungarian algorithm
(:func:`ego_sim.perception.assign.min_cost_matching`) on the Euclidean distance
between predicted track positions and the new centres, pairs farther than the
gate (default 3.0 m) refused. Birth: every
unmatched centre starts a tentative track, its velocity initialised to the
ego's (relative velocity 0, std 4 m/s). A track is confirmed after
``confirm_hits`` (default 2) updates and deleted after ``max_misses``
(default 3) scans in a row without a measurement (a tentative track at its
first miss). ``update`` returns the confirmed tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError
from ego_sim.perception.assign import min_cost_matching
from ego_sim.perception.points import as_points
from ego_sim.types import FloatArray, Track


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
        self._q = np.zeros((4, 4))
        self._q_dt = math.nan

    def _new_filter(self, xy: FloatArray, ego_speed_mps: float) -> KalmanFilter:
        return KalmanFilter(
            np.array([xy[0], xy[1], ego_speed_mps, 0.0]),
            np.diag([self.meas_std_m**2, self.meas_std_m**2, self.init_vel_std_mps**2, self.init_vel_std_mps**2]),
        )

    def _process_noise(self, dt: float) -> FloatArray:
        """Discrete white-noise acceleration, per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] * accel_std^2
        (kept for the last ``dt``: the scans come at one rate)."""
        if self._q_dt != dt:
            q1 = self.accel_std_mps2**2
            q = np.zeros((4, 4))
            for i in (0, 1):
                q[i, i] = dt**4 / 4 * q1
                q[i, i + 2] = q[i + 2, i] = dt**3 / 2 * q1
                q[i + 2, i + 2] = dt**2 * q1
            self._q, self._q_dt = q, dt
        return self._q

    def _predict(self, dt: float, ego_speed_mps: float, ego_yaw_rate_radps: float) -> None:
        if not self._tracks:
            return
        c, s = math.cos(-ego_yaw_rate_radps * dt), math.sin(-ego_yaw_rate_radps * dt)
        # [[R, R dt], [0, R]] with R = [[c, -s], [s, c]]; (-s) * dt is -(s * dt) exactly.
        cd, sd = c * dt, s * dt
        f = np.array([[c, -s, cd, -sd], [s, c, sd, cd], [0.0, 0.0, c, -s], [0.0, 0.0, s, c]])
        # -(R @ (v_e dt, 0)): the products with 0 add nothing.
        vd = ego_speed_mps * dt
        u = np.array([-(c * vd), -(s * vd)])
        q = self._process_noise(dt)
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
        z = as_points(centroids, "Tracker.update", (2,))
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
