"""Lane keeping and lane changes through the paper's steering law (eq. 8).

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
averaged over the seen borders. A lane change moves the target at
``lateral_rate_mps``, so it is a smooth manoeuvre through the same law.
Nothing here reads ground truth: only :class:`~ego_sim.types.LaneEstimate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ego_sim.perception import lanes
from ego_sim.types import CameraSpec, LaneEstimate

ASSOCIATION_GATE_M = 0.9
"""A seen border farther than this from every known road border is ignored [m]."""


@dataclass(slots=True)
class LaneKeeper:
    """Believed lateral position, lane and heading error, and the steering command.

    Args:
        spec: the camera whose lines are used.
        lane_width_m: [m].
        n_lanes: lanes on the road.
        lane: the lane the car starts in, centred (0 = right).
        lateral_rate_mps: how fast the target moves sideways during a lane change [m/s].
        max_steer_rad: steering limit [rad].
    """

    spec: CameraSpec
    lane_width_m: float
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
    _seen: list[tuple[lanes.Line, float]] = field(default_factory=list)
    _steer_rad: float = 0.0

    def __post_init__(self) -> None:
        self._gains = lanes.lateral_gains(self.spec, self.lane_width_m)
        self.position_m = self._target_m = self.lane * self.lane_width_m

    @property
    def offset_in_lane_m(self) -> float:
        """Offset from the centre of the believed lane, left positive [m]."""
        return self.position_m - self.lane * self.lane_width_m

    def _borders_m(self) -> np.ndarray:
        w = self.lane_width_m
        return -w / 2 + w * np.arange(self.n_lanes + 1)

    def predict(self, speed_mps: float, dt_s: float) -> None:
        """Dead-reckon the lateral position over ``dt_s`` [s] at ``speed_mps`` [m/s]."""
        self.position_m += speed_mps * math.sin(self.heading_err_rad) * dt_s
        self._update_lane()

    def observe(self, estimate: LaneEstimate) -> None:
        """Take a camera estimate: locate the car across the road from the borders it shows."""
        borders = self._borders_m()
        fixes, headings, seen = [], [], []
        for line in (estimate.left, estimate.right):
            if line is None:
                continue
            ground = lanes.ground_line_from_image_line(line, self.spec)
            if ground is None:
                continue
            y_m, psi = ground
            y_perp = y_m * math.cos(psi)  # the border's lateral distance from the ego's centre
            k = int(np.argmin(np.abs(borders - (self.position_m + y_perp))))
            if abs(borders[k] - (self.position_m + y_perp)) > ASSOCIATION_GATE_M:
                continue
            fixes.append(borders[k] - y_perp)
            headings.append(psi)
            seen.append((line, float(borders[k])))
        self._seen = seen
        if fixes:
            self.position_m = float(np.mean(fixes))
            self.heading_err_rad = float(np.mean(headings))
        self._update_lane()

    def _update_lane(self) -> None:
        k = round(self.position_m / self.lane_width_m)
        self.lane = min(max(k, 0), self.n_lanes - 1)

    def desired_lines(self) -> list[lanes.Line]:
        """The borders the law is steering to see: those recognised in the last frame, from the target."""
        return [lanes.image_line_of_ground_line(b - self._target_m, self.spec) for _, b in self._seen]

    def steer(self, target_lane: int, dt_s: float) -> float:
        """The steering angle to hold for the next ``dt_s`` [s] toward ``target_lane`` [rad]."""
        goal = target_lane * self.lane_width_m
        step = self.lateral_rate_mps * dt_s
        self._target_m = min(self._target_m + step, max(self._target_m - step, goal))
        if not self._seen:
            return self._steer_rad  # no border recognised in this frame: hold the last command
        e_rho = e_theta = 0.0
        for (rho, theta), border_m in self._seen:
            rho_d, theta_d = lanes.image_line_of_ground_line(border_m - self._target_m, self.spec)
            e_rho += rho_d - rho
            e_theta += theta_d - theta
        e_rho, e_theta = e_rho / len(self._seen), e_theta / len(self._seen)
        self.errors = (e_rho, e_theta)
        k_rho, k_theta = self._gains
        self._steer_rad = float(np.clip(k_rho * e_rho + k_theta * e_theta, -self.max_steer_rad, self.max_steer_rad))
        return self._steer_rad
