"""Lane keeping and lane changes through the paper's steering law (eq. 8).

The camera sees the borders of the lane the car is in. To change lanes the
desired lines are shifted toward the target lane (``desired_lines`` with a
lateral offset) and the same proportional law steers there; the offset is
ramped at ``lateral_rate_mps`` so a lane change is a smooth manoeuvre rather
than a step. When the car crosses a border the borders the camera reports
jump by one lane (``lane_switch``); the keeper then counts itself one lane
over and moves its offset by one lane width, so the command stays continuous.
Nothing here reads ground truth: it sees only :class:`~ego_sim.types.LaneEstimate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ego_sim.perception import lanes
from ego_sim.types import CameraSpec, LaneEstimate


@dataclass(slots=True)
class LaneKeeper:
    """Believed lane, offset in it, and the steering command.

    Args:
        spec: the camera whose lines are used.
        lane_width_m: [m].
        lane: the lane the car starts in (0 = right).
        lateral_rate_mps: how fast the desired offset moves during a lane change [m/s].
    """

    spec: CameraSpec
    lane_width_m: float
    lane: int = 0
    lateral_rate_mps: float = 0.8
    offset_in_lane_m: float = 0.0
    heading_err_rad: float = 0.0
    _target_offset_m: float = 0.0
    _gains: tuple[float, float] = field(default=(0.0, 0.0))
    _steer_rad: float = 0.0
    _desired: tuple[float, tuple[lanes.Line, lanes.Line]] | None = None
    errors: tuple[float, float] = (math.nan, math.nan)
    """The last (e_rho [px], e_theta [rad]) of eq. 8."""

    def __post_init__(self) -> None:
        self._gains = lanes.lateral_gains(self.spec, self.lane_width_m)

    def observe(self, estimate: LaneEstimate) -> None:
        """Take a new camera estimate: update the believed lane, offset and heading error."""
        offset = lanes.lateral_offset_from_lines(estimate, self.spec, self.lane_width_m)
        switched = lanes.lane_switch(self.offset_in_lane_m, offset, self.lane_width_m)
        if switched:
            self.lane += switched
            self._target_offset_m -= switched * self.lane_width_m
        if offset is not None:
            self.offset_in_lane_m = offset
        heading = lanes.heading_error_from_lines(estimate, self.spec)
        if heading is not None:
            self.heading_err_rad = heading

    def desired_lines(self) -> tuple[lanes.Line, lanes.Line]:
        """The borders of the current lane as seen from the (ramped) target position.

        From a point ``d`` to the left of the current lane's centre, that lane's
        borders lie at ``+-w/2 - d`` in the car's frame.
        """
        d = self._target_offset_m
        if self._desired is None or self._desired[0] != d:
            half = self.lane_width_m / 2
            lines = (
                lanes.image_line_of_ground_line(half - d, self.spec),
                lanes.image_line_of_ground_line(-half - d, self.spec),
            )
            self._desired = (d, lines)
        return self._desired[1]

    def steer(self, estimate: LaneEstimate, target_lane: int, dt_s: float) -> float:
        """The steering angle to hold for the next ``dt_s`` [s] toward ``target_lane`` [rad]."""
        goal = (target_lane - self.lane) * self.lane_width_m
        step = self.lateral_rate_mps * dt_s
        self._target_offset_m = min(self._target_offset_m + step, max(self._target_offset_m - step, goal))
        if estimate.left is None and estimate.right is None:
            return self._steer_rad  # no border seen in this frame: hold the last command
        desired = self.desired_lines()
        self.errors = lanes.lane_errors(estimate, desired) or (math.nan, math.nan)
        self._steer_rad = lanes.steering(estimate, desired, *self._gains)
        return self._steer_rad
