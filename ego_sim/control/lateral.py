"""Lane keeping and lane changes through the paper's steering law (eq. 8), and its gains.

The camera reports up to two borders of "the lane it sees". The keeper places
the car on the road from them: it knows the road's borders (at
``-w/2 + k w`` from the right lane's centre, ``k = 0 .. n_lanes``), back-projects
each seen border to the road, associates it with the known border nearest to
where the car's last position says it should be, and so measures the car's
lateral position ``p`` across the whole road [m]. Which borders the detector
happens to return while the car straddles a line does not matter: each is
recognised by where it lies, not by being "left" or "right". Between frames
(and when no border is seen) ``p`` is dead-reckoned from the speed and the
heading error.

Steering is eq. 8: for every seen border the desired line is that same road
border as seen from the *target* position (centre of the target lane, aligned
with the road), and ``delta = K_rho e_rho + K_theta e_theta`` with the errors
averaged over the seen borders (:func:`lane_errors`; with both borders of one
lane seen these are the paper's ``e_rho = (rho_ld - rho_l + rho_rd - rho_r) / 2``
and ``e_theta = (theta_ld - theta_l + theta_rd - theta_r) / 2``). The gains come
from the camera geometry and the car's wheelbase (:func:`lateral_gains`). A
lane change moves the target at ``lateral_rate_mps``, so it is a smooth
manoeuvre through the same law. Nothing here reads ground truth: only
:class:`~ego_sim.types.LaneEstimate`, whose lines follow
:mod:`ego_sim.geometry.camera`'s convention.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ego_sim.errors import UserError
from ego_sim.geometry.camera import Line, Pinhole, image_line_of_ground_line, pinhole
from ego_sim.types import CameraSpec, FloatArray, LaneEstimate

_DESIRED_CACHE_SIZE = 64
"""Desired lines a LaneKeeper remembers (a lane change passes through many targets: it starts over)."""
ASSOCIATION_GATE_M = 0.9
"""A seen border farther than this from every known road border is ignored [m]."""


def _mean(values: Sequence[float]) -> float:
    """``float(np.mean(values))`` for a handful of floats, bit for bit (numpy sums fewer than 8 from 0.0
    one after the other, then divides by the count), without numpy's per-call cost."""
    total = 0.0
    for v in values:
        total += v
    return total / len(values)


def lane_errors(
    seen: Sequence[tuple[Line, float]],
    target_m: float,
    spec: CameraSpec,
    desired: Callable[[float], Line] | None = None,
) -> tuple[float, float]:
    """Eq. 8's errors ``(e_rho [px], e_theta [rad])``: desired minus observed, averaged over ``seen``.

    Args:
        seen: at least one ``(observed line, border_m)``: a border's image line and
            that border's lateral position on the road [m] (any fixed origin, left positive).
        target_m: where the ego's centre should be, on the same axis [m]. Each border's
            desired line is the road border as a car there, aligned with the road, sees it.
        spec: the camera.
        desired: the desired line of a border at a lateral offset [m] from the target (default: its image
            line through ``spec``, :func:`~ego_sim.geometry.camera.image_line_of_ground_line`), e.g. cached.
    """
    if desired is None:
        desired = functools.partial(image_line_of_ground_line, spec=spec)
    e_rho = e_theta = 0.0
    for (rho, theta), border_m in seen:
        rho_d, theta_d = desired(border_m - target_m)
        e_rho += rho_d - rho
        e_theta += theta_d - theta
    return e_rho / len(seen), e_theta / len(seen)


def error_jacobian(spec: CameraSpec, lane_width_m: float, *, step: float = 1e-3) -> FloatArray:
    """``J`` with ``(e_rho, e_theta) ~= J @ (e_y_m, psi_rad)`` near the lane centre (small angles).

    ``e_y_m`` is the ego's lateral offset from the lane centre (left positive) [m] and
    ``psi_rad`` its heading relative to the lane (left positive) [rad]; both borders
    of the lane are seen. Computed by central differences of the exact projection
    (:func:`~ego_sim.geometry.camera.image_line_of_ground_line`).
    """
    half = lane_width_m / 2.0

    def errors(e_y: float, psi: float) -> FloatArray:
        # The borders are at lane-frame y = +-half; seen from an ego at offset e_y, yawed by psi.
        # Lateral position at the ego's centre of a line at lane-frame y: (y - e_y) / cos(psi).
        seen = [(image_line_of_ground_line((b - e_y) / math.cos(psi), spec, heading_rad=psi), b) for b in (half, -half)]
        return np.array(lane_errors(seen, 0.0, spec))

    j = np.empty((2, 2))
    j[:, 0] = (errors(step, 0.0) - errors(-step, 0.0)) / (2 * step)
    j[:, 1] = (errors(0.0, step) - errors(0.0, -step)) / (2 * step)
    return j


@functools.lru_cache(maxsize=16)  # the same camera, road and car in every episode of a campaign: 0.35 ms each
def lateral_gains(
    spec: CameraSpec,
    lane_width_m: float,
    *,
    wheelbase_m: float,
    spatial_freq_radpm: float = 0.12,
    damping: float = 0.9,
) -> tuple[float, float]:
    """``(K_rho [rad/px], K_theta [rad/rad])`` for eq. 8, from the camera geometry and the wheelbase.

    Derivation. Near the lane centre the errors are linear in the ego's lateral
    offset ``e_y`` [m] and heading error ``psi`` [rad]: ``(e_rho, e_theta) = J (e_y, psi)``
    (:func:`error_jacobian`). The kinematic model (eqs. 4-6) linearised for small
    angles, written over the distance travelled ``s = v t`` instead of time, is
    ``de_y/ds = psi``, ``dpsi/ds = delta / l`` (rear-axle reference). The state feedback
    ``delta = -k_y e_y - k_psi psi`` gives ``e_y'' + (k_psi/l) e_y' + (k_y/l) e_y = 0``:
    a second-order response over distance with natural frequency
    ``w_s = sqrt(k_y/l)`` [rad/m] and damping ``zeta = k_psi / (2 w_s l)``, the same path
    at every speed (4-11 m/s: time constants scale with 1/v; at 11 m/s
    ``w_n = v w_s = 1.3 rad/s``, far below what a 10 Hz camera's 0.1 s delay
    disturbs). So ``k_y = l w_s^2``, ``k_psi = 2 zeta w_s l`` and eq. 8's gains are
    ``[K_rho, K_theta] = -[k_y, k_psi] J^-1``. With the paper's front-axle model
    (velocity along the front wheels, eqs. 4-5) the same gains give
    ``s^2 + (k_y + k_psi/l) s + k_y/l`` (per metre): stable for any positive gains.

    Defaults ``w_s = 0.12 rad/m``, ``zeta = 0.9``: a 3.2 m lane change settles (2%)
    in about 37 m with an initial steer of about 0.12 rad.

    Args:
        spec: the camera.
        lane_width_m: lane width [m].
        wheelbase_m: ``l``, the car's distance between the axles
            (:attr:`ego_sim.world.CarParams.wheelbase_m`) [m].
        spatial_freq_radpm: ``w_s`` [rad/m].
        damping: ``zeta``.
    """
    if not (spatial_freq_radpm > 0 and damping > 0 and wheelbase_m > 0):
        raise UserError(
            "wheelbase, spatial frequency and damping must be positive",
            where="lateral_gains",
            hint=f"got l={wheelbase_m} m, w_s={spatial_freq_radpm} rad/m, zeta={damping}",
        )
    k_y = wheelbase_m * spatial_freq_radpm**2
    k_psi = 2.0 * damping * spatial_freq_radpm * wheelbase_m
    gains = -np.array([k_y, k_psi]) @ np.linalg.inv(error_jacobian(spec, lane_width_m))
    return float(gains[0]), float(gains[1])


@dataclass(slots=True)
class LaneKeeper:
    """Believed lateral position, lane and heading error, and the steering command.

    Args:
        spec: the camera whose lines are used.
        lane_width_m: [m].
        wheelbase_m: the car's distance between the axles, for the gains (:func:`lateral_gains`) [m].
        n_lanes: lanes on the road.
        lane: the lane the car starts in, centred (0 = right).
        lateral_rate_mps: how fast the target moves sideways during a lane change [m/s].
        max_steer_rad: steering limit [rad].
    """

    spec: CameraSpec
    lane_width_m: float
    wheelbase_m: float
    n_lanes: int = 2
    lane: int = 0
    lateral_rate_mps: float = 0.8
    max_steer_rad: float = 0.5
    position_m: float = 0.0
    """Lateral position of the ego's centre from the right lane's centre, left positive [m]."""
    heading_err_rad: float = 0.0
    """Heading relative to the road, left positive [rad]."""
    errors: tuple[float, float] = (math.nan, math.nan)
    """The last (e_rho [px], e_theta [rad]) of eq. 8."""
    _target_m: float = 0.0
    _gains: tuple[float, float] = field(default=(0.0, 0.0))
    _seen: list[tuple[Line, float]] = field(default_factory=list)
    _steer_rad: float = 0.0
    _desired: dict[float, Line] = field(default_factory=dict)
    _camera: Pinhole = field(init=False)
    _borders: list[float] = field(init=False)

    def __post_init__(self) -> None:
        self._gains = lateral_gains(self.spec, self.lane_width_m, wheelbase_m=self.wheelbase_m)
        self.position_m = self._target_m = self.lane * self.lane_width_m
        self._camera = pinhole(self.spec)
        self._borders = self._borders_m()

    @property
    def offset_in_lane_m(self) -> float:
        """Offset from the centre of the believed lane, left positive [m]."""
        return self.position_m - self.lane * self.lane_width_m

    def _borders_m(self) -> list[float]:
        w = self.lane_width_m
        return [-w / 2 + w * k for k in range(self.n_lanes + 1)]

    def predict(self, speed_mps: float, dt_s: float) -> None:
        """Dead-reckon the lateral position over ``dt_s`` [s] at ``speed_mps`` [m/s]."""
        self.position_m += speed_mps * math.sin(self.heading_err_rad) * dt_s
        self._update_lane()

    def observe(self, estimate: LaneEstimate) -> None:
        """Take a camera estimate: locate the car across the road from the borders it shows."""
        borders, ground_line = self._borders, self._camera.ground_line
        fixes, headings, seen = [], [], []
        for line in (estimate.left, estimate.right):
            if line is None:
                continue
            ground = ground_line(line)
            if ground is None:
                continue
            y_m, psi = ground
            y_perp = y_m * math.cos(psi)  # the border's lateral distance from the ego's centre
            gaps = [abs(b - (self.position_m + y_perp)) for b in borders]
            k = gaps.index(min(gaps))  # the nearest border (the first of equals)
            if gaps[k] > ASSOCIATION_GATE_M:
                continue
            fixes.append(borders[k] - y_perp)
            headings.append(psi)
            seen.append((line, borders[k]))
        self._seen = seen
        if fixes:
            self.position_m = _mean(fixes)
            self.heading_err_rad = _mean(headings)
        self._update_lane()

    def _update_lane(self) -> None:
        k = round(self.position_m / self.lane_width_m)
        self.lane = min(max(k, 0), self.n_lanes - 1)

    def desired_lines(self) -> list[Line]:
        """The borders the law is steering to see: those recognised in the last frame, from the target."""
        return [self._camera.image_line(b - self._target_m) for _, b in self._seen]

    def _desired_line(self, y_m: float) -> Line:
        """The image line of a road line ``y_m`` [m] to the left, aligned with the road; remembered (the target
        and borders repeat from frame to frame while the car follows its lane)."""
        line = self._desired.get(y_m)
        if line is None:
            if len(self._desired) >= _DESIRED_CACHE_SIZE:
                self._desired.clear()
            line = self._desired[y_m] = self._camera.image_line(y_m)
        return line

    def steer(self, target_lane: int, dt_s: float) -> float:
        """The steering angle to hold for the next ``dt_s`` [s] toward ``target_lane`` [rad]."""
        goal = target_lane * self.lane_width_m
        step = self.lateral_rate_mps * dt_s
        self._target_m = min(self._target_m + step, max(self._target_m - step, goal))
        if not self._seen:
            return self._steer_rad  # no border recognised in this frame: hold the last command
        e_rho, e_theta = self.errors = lane_errors(self._seen, self._target_m, self.spec, self._desired_line)
        k_rho, k_theta = self._gains
        lim = self.max_steer_rad  # np.clip's result on a scalar, at a tenth of its cost
        self._steer_rad = float(min(max(k_rho * e_rho + k_theta * e_theta, -lim), lim))
        return self._steer_rad
