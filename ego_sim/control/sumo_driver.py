"""The ``sumo`` comparison policy: SUMO's own models drive the ego's twin and the MuJoCo car follows it.

The twin is handed to SUMO (:meth:`~ego_sim.traffic.Traffic.release_ego`):
Krauss car-following sets its speed and LC2013 its lane changes, as for any
SUMO car. Every step this driver asks the MuJoCo car for the twin's speed,
corrected by how far the MuJoCo car is behind or ahead of the twin, and for
the twin's lane (the lane keeper steers there, eq. 8). It has no policy to
consult: :meth:`decide` never answers, so the episode has no chosen action.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from ego_sim.control.behavior import KEEP, OVERTAKE, STEADY, Command, Counters
from ego_sim.types import Surroundings, VehicleState

POSITION_GAIN_PER_S = 0.5
"""Speed added per metre the MuJoCo car is behind the twin [1/s]."""
LEAVING_OFFSET_M = 0.2
"""The twin counts as changing lanes once its centre is this far from its lane's centre [m] (SUMO moves it
across over ``--lanechange.duration``; its lane index switches only when its centre crosses the line)."""
CATCH_UP_DECEL_MPS2 = 3.0
"""While the MuJoCo car is still in another lane than the twin, it keeps a speed it can brake from at this
deceleration [m/s^2] behind the car ahead in its own lane (SUMO's twin no longer sees that car)."""


@dataclass(slots=True)
class SumoDriver:
    """Follows the twin SUMO drives. ``twin`` returns it after the last SUMO step; ``ego_x`` the MuJoCo car's x [m];
    ``start_lane`` the lane both start in (0 = right): a lane to its left counts as overtaking."""

    twin: Callable[[], VehicleState | None]
    ego_x_m: Callable[[], float]
    lane_center_y_m: tuple[float, ...]
    ego_length_m: float = 4.5
    other_length_m: float = 4.5
    behavior: str = STEADY
    target_lane: int = 0
    counters: Counters = field(default_factory=Counters)
    start_lane: int = 0
    _lane: int = 0

    def __post_init__(self) -> None:
        self._lane = self.target_lane = self.start_lane

    def decide(self, s: Surroundings) -> str | None:
        return None

    def step(self, s: Surroundings, dt_s: float) -> Command:
        twin = self.twin()
        if twin is None:
            return Command(self.behavior, "lane_follow", self.target_lane, s.ego_speed_mps)
        lane = self._twin_target(twin)
        if lane != self._lane:
            # SUMO changes the twin's lane: the MuJoCo car follows it across (counted as overtakes: left then right).
            if lane > self._lane:
                self.counters.overtakes_started += 1
            elif self.counters.overtakes_completed < self.counters.overtakes_started:
                self.counters.overtakes_completed += 1
            self._lane = self.target_lane = lane
        speed = max(0.0, twin.speed_mps + POSITION_GAIN_PER_S * (twin.x_m - self.ego_x_m()))
        if s.lane != self.target_lane:
            speed = min(speed, self._catch_up_cap(s))
        self.behavior = (
            OVERTAKE if self._lane > self.start_lane else (KEEP if twin.speed_mps < s.ego_speed_mps - 0.5 else STEADY)
        )
        phase = "lane_follow" if s.lane == self.target_lane else "change_left"
        return Command(self.behavior, phase, self.target_lane, speed)

    def _twin_target(self, twin: VehicleState) -> int:
        """The lane the twin is in or moving into."""
        if twin.lane < 0:
            return self._lane
        # SUMO's lane is the one under the front bumper; the twin leaves it when its front is off the
        # lane's centre and heading further away (arriving from the side, it heads back to the centre).
        front_y_m = twin.y_m + twin.length_m / 2 * math.sin(twin.heading_rad)
        offset = front_y_m - self.lane_center_y_m[twin.lane]
        if abs(offset) > LEAVING_OFFSET_M and offset * math.sin(twin.heading_rad) > 0:
            return min(max(twin.lane + (1 if offset > 0 else -1), 0), len(self.lane_center_y_m) - 1)
        return twin.lane

    def _catch_up_cap(self, s: Surroundings) -> float:
        """The speed from which the MuJoCo car can still stop 1 m behind the car ahead in its current lane [m/s]."""
        half = s.lane_width_m / 2
        ahead = [t for t in s.tracks if t.x_m > 0.0 and abs(t.y_m + s.offset_in_lane_m) < half]
        if not ahead:
            return float("inf")
        lead = min(ahead, key=lambda t: t.x_m)
        gap_m = lead.x_m - (self.ego_length_m + self.other_length_m) / 2 - 1.0
        v_lead = max(0.0, s.ego_speed_mps + lead.vx_mps)
        return v_lead + math.sqrt(2 * CATCH_UP_DECEL_MPS2 * max(gap_m, 0.0))
