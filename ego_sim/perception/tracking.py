"""Car centres -> constant-velocity Kalman tracks (the paper's Sect. 4.2, third step).

:class:`Tracker` keeps one constant-velocity Kalman filter (:class:`CVFilter`)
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

Measurement noise (:meth:`Tracker.measurement_cov`). A centre's error is not the same
in every direction. Along the line of sight it comes from ranges (0.1 m noise, a face's
median over many points); across it, a face's ends are found only where a beam hits:
neighbouring beams of a lidar with azimuth step ``a`` [rad] are ``range * a`` apart at
that range (0.52 m at 30 m for 1 deg), so each end found lies inside the true one by
an amount roughly uniform over that spacing, variance ``(range * a)^2 / 12``. A car
seen end on (straight behind or ahead) has its lateral centre set by those ends and
nothing else. Given the lidar's step, the measurement covariance is
``meas_std^2 I + (range * a)^2 / 12 t t^T``, ``t`` the unit vector across the line of
sight: ``[[s0^2 + k y^2, -k x y], [-k x y, s0^2 + k x^2]]`` with ``k = a^2 / 12``;
without it, ``meas_std^2 I``.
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


class CVFilter:
    """The tracker's Kalman filter on plain floats: state (x, y, vx, vy), ``F = [[R, R dt], [0, R]]``
    (R a rotation), per-axis white-noise acceleration, a position measurement. The estimates
    of filterpy's ``KalmanFilter.predict`` / ``update`` with those matrices, to rounding
    (the tests hold them to 1e-12); several times faster, since NumPy's per-call cost
    dominates 4 x 4 matrices, and without filterpy's import of SciPy's statistics.

    The covariance is kept as its 10 distinct entries; the measurement update is
    ``P - K S K^T`` (equal to the Joseph form for the optimal gain).
    """

    __slots__ = ("pu", "puu", "puv", "pv", "pvv", "px", "pxu", "pxv", "pxx", "pxy", "py", "pyu", "pyv", "pyy")

    def __init__(self, x_m: float, y_m: float, vx_mps: float, vy_mps: float, pos_var: float, vel_var: float) -> None:
        self.px, self.py, self.pu, self.pv = x_m, y_m, vx_mps, vy_mps
        # Covariance entries: x, y position; u, v velocity (x, y axes).
        self.pxx, self.pxy, self.pyy = pos_var, 0.0, pos_var
        self.pxu = self.pxv = self.pyu = self.pyv = 0.0
        self.puu, self.puv, self.pvv = vel_var, 0.0, vel_var

    @property
    def x(self) -> FloatArray:
        """The state (x, y, vx, vy) as an array."""
        return np.array([self.px, self.py, self.pu, self.pv])

    @property
    def P(self) -> FloatArray:
        """The covariance (4, 4) as an array."""
        a, b, c, d = self.pxx, self.pxy, self.pxu, self.pxv
        return np.array(
            [
                [a, b, c, d],
                [b, self.pyy, self.pyu, self.pyv],
                [c, self.pyu, self.puu, self.puv],
                [d, self.pyv, self.puv, self.pvv],
            ]
        )

    def predict(
        self, c: float, s: float, dt: float, q_pos: float, q_cross: float, q_vel: float, ux: float, uy: float
    ) -> None:
        """``x' = F x + (ux, uy, 0, 0)``, ``P' = F P F^T + Q``; R = [[c, -s], [s, c]], Q per axis
        [[q_pos, q_cross], [q_cross, q_vel]]."""
        # A = [[I, dt I], [0, I]] first, then R on every 2 x 2 block.
        x, y = self.px + dt * self.pu, self.py + dt * self.pv
        self.px, self.py = c * x - s * y + ux, s * x + c * y + uy
        self.pu, self.pv = c * self.pu - s * self.pv, s * self.pu + c * self.pv
        pxu, pxv, pyu, pyv, puu, puv, pvv = self.pxu, self.pxv, self.pyu, self.pyv, self.puu, self.puv, self.pvv
        # A P A^T: position block, cross block (rows x, y; columns u, v), velocity block unchanged.
        axx = self.pxx + dt * (2.0 * pxu + dt * puu)
        axy = self.pxy + dt * (pxv + pyu + dt * puv)
        ayy = self.pyy + dt * (2.0 * pyv + dt * pvv)
        cxu, cxv, cyu, cyv = pxu + dt * puu, pxv + dt * puv, pyu + dt * puv, pyv + dt * pvv
        # R M R^T of each block, then Q.
        cc, ss, cs = c * c, s * s, c * s
        self.pxx = cc * axx - 2.0 * cs * axy + ss * ayy + q_pos
        self.pyy = ss * axx + 2.0 * cs * axy + cc * ayy + q_pos
        self.pxy = cs * (axx - ayy) + (cc - ss) * axy
        # Cross block M = [[cxu, cxv], [cyu, cyv]]: R M R^T.
        m11, m12 = c * cxu - s * cyu, c * cxv - s * cyv  # rows of R M
        m21, m22 = s * cxu + c * cyu, s * cxv + c * cyv
        self.pxu = c * m11 - s * m12 + q_cross
        self.pxv = s * m11 + c * m12
        self.pyu = c * m21 - s * m22
        self.pyv = s * m21 + c * m22 + q_cross
        self.puu = cc * puu - 2.0 * cs * puv + ss * pvv + q_vel
        self.pvv = ss * puu + 2.0 * cs * puv + cc * pvv + q_vel
        self.puv = cs * (puu - pvv) + (cc - ss) * puv

    def update(self, zx: float, zy: float, rxx: float, rxy: float, ryy: float) -> None:
        """Correct with a measured position (zx, zy), noise covariance ``[[rxx, rxy], [rxy, ryy]]``."""
        s11, s12, s22 = self.pxx + rxx, self.pxy + rxy, self.pyy + ryy
        det = s11 * s22 - s12 * s12
        i11, i12, i22 = s22 / det, -s12 / det, s11 / det  # S^-1
        # G = P H^T: the first two columns of P, one row per state; K = G S^-1.
        g = ((self.pxx, self.pxy), (self.pxy, self.pyy), (self.pxu, self.pyu), (self.pxv, self.pyv))
        k = [(a * i11 + b * i12, a * i12 + b * i22) for a, b in g]
        ex, ey = zx - self.px, zy - self.py
        self.px += k[0][0] * ex + k[0][1] * ey
        self.py += k[1][0] * ex + k[1][1] * ey
        self.pu += k[2][0] * ex + k[2][1] * ey
        self.pv += k[3][0] * ex + k[3][1] * ey
        # P - K S K^T = P - K G^T.
        (kx, ky, ku, kv), (gx, gy, gu, gv) = k, g
        self.pxx -= kx[0] * gx[0] + kx[1] * gx[1]
        self.pxy -= kx[0] * gy[0] + kx[1] * gy[1]
        self.pyy -= ky[0] * gy[0] + ky[1] * gy[1]
        self.pxu -= kx[0] * gu[0] + kx[1] * gu[1]
        self.pxv -= kx[0] * gv[0] + kx[1] * gv[1]
        self.pyu -= ky[0] * gu[0] + ky[1] * gu[1]
        self.pyv -= ky[0] * gv[0] + ky[1] * gv[1]
        self.puu -= ku[0] * gu[0] + ku[1] * gu[1]
        self.puv -= ku[0] * gv[0] + ku[1] * gv[1]
        self.pvv -= kv[0] * gv[0] + kv[1] * gv[1]


@dataclass(slots=True)
class _TrackState:
    id: int
    kf: CVFilter
    born_s: float
    hits: int = 1
    misses: int = 0


class Tracker:
    """Constant-velocity Kalman tracks of car centres (see the module docstring).

    Args:
        dt_s: nominal scan period [s] (used when ``update`` is first called).
        meas_std_m: std of a centre measurement per axis [m]; across the line of sight the
            beam spacing's share is added when ``update`` is given the lidar's azimuth step.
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
        self._r = self.meas_std_m**2

    def measurement_cov(self, x_m: float, y_m: float, azimuth_step_deg: float | None) -> tuple[float, float, float]:
        """The covariance (xx, xy, yy) [m^2] of a centre measured at (x, y) [m] (the module docstring)."""
        r = self._r
        if azimuth_step_deg is None:
            return r, 0.0, r
        # Beam spacing = range * step; an end's error ~ uniform over it: variance spacing^2 / 12,
        # across the line of sight (unit t = (-y, x) / range), so range^2 cancels.
        k = math.radians(azimuth_step_deg) ** 2 / 12.0
        return r + k * y_m * y_m, -k * x_m * y_m, r + k * x_m * x_m

    def _new_filter(self, x_m: float, y_m: float, ego_speed_mps: float) -> CVFilter:
        return CVFilter(x_m, y_m, ego_speed_mps, 0.0, self.meas_std_m**2, self.init_vel_std_mps**2)

    def _predict(self, dt: float, ego_speed_mps: float, ego_yaw_rate_radps: float) -> None:
        c, s = math.cos(-ego_yaw_rate_radps * dt), math.sin(-ego_yaw_rate_radps * dt)
        # The ego's displacement -(R (v_e dt, 0)).
        vd = ego_speed_mps * dt
        ux, uy = -(c * vd), -(s * vd)
        q1 = self.accel_std_mps2**2
        # Discrete white-noise acceleration, per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]].
        q_pos, q_cross, q_vel = dt**4 / 4 * q1, dt**3 / 2 * q1, dt**2 * q1
        for t in self._tracks:
            t.kf.predict(c, s, dt, q_pos, q_cross, q_vel, ux, uy)

    def update(
        self,
        centroids: npt.ArrayLike,
        time_s: float,
        ego_speed_mps: float = 0.0,
        ego_yaw_rate_radps: float = 0.0,
        azimuth_step_deg: float | None = None,
    ) -> list[Track]:
        """Advance the tracks to ``time_s`` [s] and correct them with this scan's car centres.

        Args:
            centroids: (k, 2) car centres from :func:`cluster`, ego frame at ``time_s`` [m].
            time_s: the scan's time [s]; must not go backwards.
            ego_speed_mps: the ego's forward speed [m/s] (odometry).
            ego_yaw_rate_radps: the ego's yaw rate [rad/s] (odometry).
            azimuth_step_deg: the lidar's horizontal resolution [deg], for the measurement
                noise across the line of sight; None: ``meas_std_m`` in every direction.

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

        zs = z.tolist()
        matched_t: set[int] = set()
        matched_z: set[int] = set()
        if self._tracks and zs:
            pred = np.array([(t.kf.px, t.kf.py) for t in self._tracks])
            cost = np.hypot(pred[:, None, 0] - z[None, :, 0], pred[:, None, 1] - z[None, :, 1]).tolist()
            for r, c in min_cost_matching(cost):
                if cost[r][c] <= self.gate_m:
                    t = self._tracks[r]
                    zx, zy = zs[c]
                    t.kf.update(zx, zy, *self.measurement_cov(zx, zy, azimuth_step_deg))
                    t.hits += 1
                    t.misses = 0
                    matched_t.add(r)
                    matched_z.add(c)
        survivors: list[_TrackState] = []
        for i, t in enumerate(self._tracks):
            if i not in matched_t:
                t.misses += 1
                confirmed = t.hits >= self.confirm_hits
                if t.misses >= (self.max_misses if confirmed else 1):
                    continue
            survivors.append(t)
        speed = float(ego_speed_mps)
        for c, (zx, zy) in enumerate(zs):
            if c not in matched_z:
                survivors.append(_TrackState(self._next_id, self._new_filter(zx, zy, speed), float(time_s)))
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
                x_m=t.kf.px,
                y_m=t.kf.py,
                vx_mps=t.kf.pu - v_e,
                vy_mps=t.kf.pv,
                age_s=now - t.born_s,
            )
            for t in self._tracks
            if t.hits >= self.confirm_hits
        ]
