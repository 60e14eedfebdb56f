"""The behavior finite-state machine and the longitudinal controller.

The policy picks one of the paper's three behaviors; this module carries it
out. Behaviors and their manoeuvre phases:

* ``steady_motion``: follow the current lane at the cruise speed.
* ``keep_distance``: follow the current lane behind the car ahead at a safe
  gap (constant time-gap law), whatever its speed.
* ``overtaking``: a manoeuvre in four phases: ``prepare``, keeping distance
  in the right lane until a decision finds the left lane safe to enter (free
  beside the ego with a margin, nobody behind in it closing in within 3 s,
  nobody ahead in it nearer than the keep-distance gap), as a driver waits
  for a gap before indicating; ``change_left`` to the left lane; ``pass`` the
  slower car; ``change_right`` back to the right lane once it is clear
  behind. It aborts back to the right lane if, while the ego is still
  crossing, the left lane fills up beside it, a car closes in from behind, or
  a car ahead in it comes nearer than the keep-distance gap. While crossing,
  the speed law keeps its gap to the nearest car ahead in either lane.

  Starting needs a margin that aborting does not (hysteresis): a car level
  with the ego's lane change, on the border of the W region, would otherwise
  start and abort the manoeuvre at every decision as it drifts across.

The policy is consulted only while lane-following in the right lane, which
includes ``prepare`` (the ego is still in its lane; the policy may call the
overtake off when the scene changes). From ``change_left`` on the decision is
made: the paper's policy has no state for "in the left lane". An overtake
counts as *started* when the ego starts to change lanes, *aborted* when it
turns back before reaching the left lane, *completed* when it is back in the
right lane after passing.

Perceived cars arrive as :class:`~ego_sim.types.Track` records in the ego
frame (x forward, y left; velocities relative to the ego) whether they come
from the lidar tracker or from ground truth, so this module never knows which.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from ego_sim import vtypes
from ego_sim.types import Surroundings, Track

STEADY = "steady_motion"
KEEP = "keep_distance"
OVERTAKE = "overtaking"
BEHAVIORS = (STEADY, KEEP, OVERTAKE)

LANE_FOLLOWING = ("lane_follow", "prepare")
"""Phases in which the ego follows its lane (no lane change under way)."""

PolicyLookup = Callable[[Mapping[str, bool]], str]


@dataclass(frozen=True, slots=True)
class DriverConfig:
    """Parameters of the behaviors.

    Attributes:
        cruise_mps: steady-motion and overtaking speed [m/s].
        time_gap_s: keep-distance time gap [s] (desired gap = standstill_gap_m + time_gap_s * v).
        standstill_gap_m: bumper-to-bumper gap at standstill [m].
        k_gap_per_s: gain from gap error to speed [1/s].
        accel_max_mps2: largest speed-command increase rate [m/s^2].
        decel_max_mps2: largest speed-command decrease rate [m/s^2].
        other_length_m: assumed length of a perceived car (centre to bumper is half of it) [m];
            default: SUMO's ``car`` type.
        ego_length_m: the ego's length [m]; default: SUMO's ``ego`` type (the MuJoCo chassis).
        return_behind_m: the overtaken lane counts as clear behind once no car's centre
            is within this distance behind the ego's centre in it [m].
        merge_time_s: how long a return to the right lane takes; a car in that lane must
            not close the gap within it [s].
        settle_offset_m: a lane change is complete when the ego's lateral offset from the
            target lane's centre is below this [m].
        start_clearance_m: a lane change starts only when no car in the target lane has its
            centre within this distance of the ego's centre along the road [m]; it aborts only
            when one enters the W region (6 m, ``RegionGeometry.beside_half_m``), so a car
            drifting along that border does not make the ego start and abort over and over.
    """

    cruise_mps: float
    time_gap_s: float = 1.0
    standstill_gap_m: float = 4.0
    k_gap_per_s: float = 0.6
    accel_max_mps2: float = 2.5
    decel_max_mps2: float = 7.0
    other_length_m: float = field(default_factory=lambda: vtypes.car().length_m)
    ego_length_m: float = field(default_factory=lambda: vtypes.ego().length_m)
    return_behind_m: float = 9.0
    merge_time_s: float = 3.0
    settle_offset_m: float = 0.35
    start_clearance_m: float = 8.0


@dataclass(slots=True)
class Counters:
    decisions: int = 0
    overtakes_started: int = 0
    overtakes_completed: int = 0
    overtakes_aborted: int = 0


@dataclass(frozen=True, slots=True)
class Command:
    """What the driver asks of the controllers for the next step."""

    behavior: str
    phase: str
    target_lane: int
    speed_mps: float


@dataclass(slots=True)
class Driver:
    """The behavior FSM. Call :meth:`step` every co-simulation step.

    Args:
        policy: maps the four fluents to an action name (``Policy.action``).
        config: behavior parameters.
        n_lanes: lanes on the road.
        guards: False: carry out the policy's action without the FSM's own safety checks (an overtake
            changes lanes at once, whatever is beside or closing from behind, and never aborts), so a
            campaign tests the policy itself. The return to the right lane still waits until it is clear.
    """

    policy: PolicyLookup
    config: DriverConfig
    n_lanes: int = 2
    guards: bool = True
    behavior: str = STEADY
    phase: str = "lane_follow"
    target_lane: int = 0
    counters: Counters = field(default_factory=Counters)
    last_decision: str | None = None
    _speed_cmd_mps: float | None = None

    def decide(self, s: Surroundings) -> str | None:
        """Consult the policy if the FSM is lane-following in the right lane; return the action or None."""
        if self.phase not in LANE_FOLLOWING or s.lane != 0:
            return None
        action = self.policy(s.occupancy.fluents())
        self.counters.decisions += 1
        self.last_decision = action
        if action not in BEHAVIORS:
            # ego_sim.episode.check_policy refuses such a policy before an episode starts.
            raise ValueError(f"the policy answered {action!r}, which no behavior carries out")
        if action == OVERTAKE and self.n_lanes > 1:
            self.behavior = OVERTAKE
            if not self.guards or (
                s.occupancy.free_W and self._closing_ok(s) and self._left_lane_open(s, starting=True)
            ):
                self.phase, self.target_lane = "change_left", s.lane + 1
                self.counters.overtakes_started += 1
            else:
                self.phase = "prepare"
        else:  # keep distance, steady motion, or an overtake on a one-lane road (it keeps a safe gap)
            self.behavior, self.phase = (KEEP if action == OVERTAKE else action), "lane_follow"
        return action

    def step(self, s: Surroundings, dt_s: float) -> Command:
        """Advance the manoeuvre phases and compute the speed command for the next ``dt_s`` [s]."""
        self._advance_phase(s)
        return Command(self.behavior, self.phase, self.target_lane, self._speed(s, dt_s))

    def _advance_phase(self, s: Surroundings) -> None:
        settled = s.lane == self.target_lane and abs(s.offset_in_lane_m) < self.config.settle_offset_m
        if self.phase == "change_left":
            if s.lane == self.target_lane:
                if settled:
                    self.phase = "pass"
            elif self.guards and (
                not s.occupancy.free_W or not self._closing_ok(s) or not self._left_lane_open(s, starting=False)
            ):
                # The target lane filled up beside, just behind or just ahead of us before we crossed: go back.
                self.phase, self.target_lane = "change_right", s.lane
                self.counters.overtakes_aborted += 1
        elif self.phase == "pass":
            if self._right_lane_clear(s):
                self.phase, self.target_lane = "change_right", s.lane - 1
        elif self.phase == "change_right" and settled:
            if self.counters.overtakes_aborted + self.counters.overtakes_completed < self.counters.overtakes_started:
                self.counters.overtakes_completed += 1
            self.phase, self.behavior = "lane_follow", KEEP if not s.occupancy.free_N else STEADY

    def _right_lane_clear(self, s: Surroundings) -> bool:
        """The lane to the right can be merged into: nobody close behind or closing in from behind, and
        the nearest car ahead far enough that the ego would not have to brake hard behind it."""
        if s.lane == 0:
            return True
        cfg, half = self.config, s.lane_width_m / 2
        for t in s.tracks:
            y_rel = t.y_m + s.offset_in_lane_m  # relative to our lane's centre
            if not -3 * half < y_rel <= -half:
                continue
            if t.x_m < 0.0:
                gap_m = -t.x_m - (cfg.other_length_m + cfg.ego_length_m) / 2
                if t.x_m > -cfg.return_behind_m or gap_m < max(t.vx_mps, 0.0) * cfg.merge_time_s:
                    return False
            else:
                gap_m = t.x_m - (cfg.other_length_m + cfg.ego_length_m) / 2
                closing_mps = max(-t.vx_mps, 0.0)
                needed_m = cfg.standstill_gap_m + cfg.time_gap_s * s.ego_speed_mps + closing_mps * cfg.merge_time_s
                if gap_m < needed_m:
                    return False
        return True

    def _closing_ok(self, s: Surroundings, horizon_s: float = 3.0) -> bool:
        """No car behind in the lane to the left would reach the ego within ``horizon_s`` [s]."""
        half = s.lane_width_m / 2
        centres_m = (self.config.other_length_m + self.config.ego_length_m) / 2
        for t in s.tracks:
            if t.x_m < 0.0 and half <= t.y_m + s.offset_in_lane_m < 3 * half and t.vx_mps > 0.0:
                gap_m = -t.x_m - centres_m
                if gap_m < t.vx_mps * horizon_s:
                    return False
        return True

    def _left_lane_open(self, s: Surroundings, *, starting: bool) -> bool:
        """The lane to the left has room: when ``starting``, no car level with the ego within
        ``start_clearance_m``; always, no car ahead in it nearer than the keep-distance gap unless
        it pulls away."""
        cfg, half = self.config, s.lane_width_m / 2
        for t in s.tracks:
            if not half <= t.y_m + s.offset_in_lane_m < 3 * half:
                continue
            if starting and abs(t.x_m) <= cfg.start_clearance_m:
                return False
            if t.x_m > 0.0 and t.vx_mps <= 0.0 and self._gap_m(t) < self._desired_gap_m(s):
                return False
        return True

    def _gap_m(self, leader: Track) -> float:
        """Bumper-to-bumper gap to a car ahead [m]."""
        return leader.x_m - (self.config.other_length_m + self.config.ego_length_m) / 2

    def _desired_gap_m(self, s: Surroundings) -> float:
        """The keep-distance gap at the ego's speed [m]."""
        return self.config.standstill_gap_m + self.config.time_gap_s * s.ego_speed_mps

    def _speed(self, s: Surroundings, dt_s: float) -> float:
        cfg = self.config
        target = cfg.cruise_mps
        leaders = [_leader(s)]
        if self.phase == "change_left" and self.target_lane != s.lane:
            leaders.append(_leader(s, lanes_left=self.target_lane - s.lane))  # crossing: both lanes ahead
        if self.behavior in (KEEP, OVERTAKE) or self.phase != "lane_follow":
            for leader in leaders:
                if leader is None:
                    continue
                v_lead = max(0.0, s.ego_speed_mps + leader.vx_mps)
                gap_error_m = self._gap_m(leader) - self._desired_gap_m(s)
                target = min(target, max(0.0, v_lead + cfg.k_gap_per_s * gap_error_m))
        prev = s.ego_speed_mps if self._speed_cmd_mps is None else self._speed_cmd_mps
        cmd = min(prev + cfg.accel_max_mps2 * dt_s, max(prev - cfg.decel_max_mps2 * dt_s, target))
        self._speed_cmd_mps = cmd
        return cmd


def _leader(s: Surroundings, lanes_left: int = 0) -> Track | None:
    """The nearest perceived car ahead in the ego's current lane, or in the lane ``lanes_left`` to its left."""
    half = s.lane_width_m / 2
    centre_m = lanes_left * s.lane_width_m
    ahead = [t for t in s.tracks if t.x_m > 0.0 and abs(t.y_m + s.offset_in_lane_m - centre_m) < half]
    return min(ahead, key=lambda t: t.x_m, default=None)
