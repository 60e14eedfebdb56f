"""The behavior finite-state machine and the longitudinal controller.

The policy picks an action; the rules file's vocabulary maps it to one of the
manoeuvres of :mod:`ego_sim.vocabulary`; this module carries it out.
Manoeuvres and their phases:

* ``steady_motion``: follow the current lane at the cruise speed.
* ``keep_distance``: follow the current lane behind the car ahead at a safe
  gap (constant time-gap law), whatever its speed.
* ``overtaking``: the paper's manoeuvre in four phases: ``prepare``, keeping
  distance in the lane until a decision finds the lane on the left safe to
  enter (free beside the ego with a margin, nobody behind in it closing in
  within 3 s, nobody ahead in it nearer than the keep-distance gap), as a
  driver waits for a gap before indicating; ``change_left`` to that lane;
  ``pass`` the slower car; ``change_right`` back to the lane it came from once
  that is clear behind. It aborts back to its lane if, while the ego is still
  crossing, the lane on the left fills up beside it, a car closes in from
  behind, or a car ahead in it comes nearer than the keep-distance gap. While
  crossing (either way), the speed law keeps its gap to the nearest car ahead
  in the lane under the ego's centre, in the lane it heads for, and to any car
  ahead whose footprint its own still overlaps across the road (so the car in
  the lane it leaves counts until its body is out of that lane, whichever lane
  its centre is in); and it does not speed up while any of them is nearer than
  the keep-distance gap.
* ``change_left`` / ``change_right``: one lane to that side, with the same
  ``prepare`` wait, the same safety checks (mirrored for the right) and the
  same abort; then lane-following in the new lane.
* ``change_lane``: on a two-lane road, ``change_left`` from the right lane and
  ``change_right`` from the left lane.

Starting a lane change needs a margin that aborting does not (hysteresis): a
car level with the ego's lane change, on the border of the W (or E) region,
would otherwise start and abort the manoeuvre at every decision as it drifts
across.

A manoeuvre toward a side with no lane keeps a safe gap instead, as does an
action with no manoeuvre.

The policy is consulted while lane-following, in any lane, which includes
``prepare`` (the ego is still in its lane; the policy may call the change off
when the scene changes). Once the ego crosses, the decision is made: the
paper's policy has no state for "in the left lane". An overtake counts as
*started* when the ego starts to change lanes, *aborted* when it turns back
before reaching the lane on the left, *completed* when it is back in its lane
after passing.

Perceived cars arrive as :class:`~ego_sim.types.Track` records in the ego
frame (x forward, y left; velocities relative to the ego) whether they come
from the lidar tracker or from ground truth, so this module never knows which.
That frame turns with the ego: during a lane change (heading up to about
0.14 rad off the road) a car 18 m ahead in the same lane shows 2.5 m to the
side. The speed law and the FSM's checks therefore turn the tracks into the
road frame by the ego's heading relative to the road (the lane keeper's camera
estimate, ``Surroundings.heading_rad``). The regions (the policy's state) stay
in the ego frame, as in the paper; the policy is consulted only while
lane-following, with the ego nearly aligned with its lane.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from ego_sim import vtypes
from ego_sim.types import Surroundings, Track
from ego_sim.vocabulary import CHANGE_LANE, CHANGE_LEFT, CHANGE_RIGHT, KEEP, OVERTAKE, STEADY

BEHAVIORS = (STEADY, KEEP, OVERTAKE, CHANGE_LEFT, CHANGE_RIGHT)

LANE_FOLLOWING = ("lane_follow", "prepare")
"""Phases in which the ego follows its lane (no lane change under way)."""

PolicyLookup = Callable[[Mapping[str, bool]], str]

Decide = Callable[[Surroundings], tuple[str, str]]
"""What to do in the surroundings: (the rules file's action, the manoeuvre it maps to)."""

_SIDE = {OVERTAKE: 1, CHANGE_LEFT: 1, CHANGE_RIGHT: -1}
_CROSSING = {1: "change_left", -1: "change_right"}


def paper_decider(lookup: PolicyLookup) -> Decide:
    """The paper's policy on the paper's four regions: its actions are the manoeuvres of the same name."""

    def decide(s: Surroundings) -> tuple[str, str]:
        action = lookup(s.occupancy.fluents())
        return action, action

    return decide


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
        ego_width_m: the ego's width [m]; default: SUMO's ``ego`` type.
        other_width_m: assumed width of a perceived car [m]; default: SUMO's ``car`` type.
        lateral_margin_m: while changing lanes, a car ahead whose footprint comes within this of the ego's
            across the road limits the ego's speed, whatever lane either centre is in [m].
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
    ego_width_m: float = field(default_factory=lambda: vtypes.ego().width_m)
    other_width_m: float = field(default_factory=lambda: vtypes.car().width_m)
    lateral_margin_m: float = 0.3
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
        policy: the decision in the surroundings: (action, manoeuvre); see
            :func:`paper_decider` and :class:`ego_sim.rulebook.Rulebook`.
        config: behavior parameters.
        n_lanes: lanes on the road.
        target_lane: the lane the ego starts in (0 = right).
        guards: False: carry out the policy's action without the FSM's own safety checks (a lane change
            starts at once, whatever is beside or closing from behind, and never aborts), so a campaign
            tests the policy itself. The return from an overtake still waits until its lane is clear.
    """

    policy: Decide
    config: DriverConfig
    n_lanes: int = 2
    guards: bool = True
    behavior: str = STEADY
    phase: str = "lane_follow"
    target_lane: int = 0
    counters: Counters = field(default_factory=Counters)
    last_decision: str | None = None
    _speed_cmd_mps: float | None = None
    _side: int = 0  # the side of the lane change under way: +1 left, -1 right
    _outbound: bool = False  # crossing away from the lane the manoeuvre started in
    # The last speed target (_speed_target), the surroundings and (behavior, phase, target lane) it is for.
    _target: tuple[float, bool] = (0.0, False)
    _target_of: Surroundings | None = None
    _target_key: tuple[str, str, int] = ("", "", 0)

    def decide(self, s: Surroundings) -> str | None:
        """Consult the policy if the FSM is lane-following; return the action or None."""
        if self.phase not in LANE_FOLLOWING:
            return None
        action, manoeuvre = self.policy(s)
        self.counters.decisions += 1
        self.last_decision = action
        if manoeuvre == CHANGE_LANE:
            manoeuvre = CHANGE_LEFT if s.lane == 0 else CHANGE_RIGHT
        if manoeuvre not in BEHAVIORS:
            # The rulebook and ego_sim.episode.check_policy refuse such a policy before an episode starts.
            raise ValueError(f"the policy answered {action!r} ({manoeuvre!r}), which no behavior carries out")
        side = _SIDE.get(manoeuvre, 0)
        if side and 0 <= s.lane + side < self.n_lanes:
            self.behavior, self._side = manoeuvre, side
            if not self.guards or (
                _side_free(s, side) and self._closing_ok(s, side) and self._side_lane_open(s, side, starting=True)
            ):
                self.phase, self.target_lane, self._outbound = _CROSSING[side], s.lane + side, True
                if manoeuvre == OVERTAKE:
                    self.counters.overtakes_started += 1
            else:
                self.phase = "prepare"
        else:
            # No manoeuvre, or a lane change toward a side with no lane: keep a safe gap.
            self.behavior, self.phase = (manoeuvre if manoeuvre in (KEEP, STEADY) else KEEP), "lane_follow"
        return action

    def step(self, s: Surroundings, dt_s: float) -> Command:
        """Advance the manoeuvre phases and compute the speed command for the next ``dt_s`` [s]."""
        self._advance_phase(s)
        return Command(self.behavior, self.phase, self.target_lane, self._speed(s, dt_s))

    def _advance_phase(self, s: Surroundings) -> None:
        settled = s.lane == self.target_lane and abs(s.offset_in_lane_m) < self.config.settle_offset_m
        side = self._side
        if self.phase in _CROSSING.values() and self._outbound:
            if s.lane == self.target_lane:
                if settled:
                    self._outbound = False
                if settled and self.behavior == OVERTAKE:
                    self.phase = "pass"
                elif settled:
                    self.phase, self.behavior = "lane_follow", KEEP if not s.occupancy.free_N else STEADY
            elif self.guards and (
                not _side_free(s, side)
                or not self._closing_ok(s, side)
                or not self._side_lane_open(s, side, starting=False)
            ):
                # The target lane filled up beside, just behind or just ahead of us before we crossed: go back.
                self.phase, self.target_lane, self._outbound = _CROSSING[-side], s.lane, False
                if self.behavior == OVERTAKE:
                    self.counters.overtakes_aborted += 1
        elif self.phase == "pass":
            if self._lane_clear(s, -side):
                self.phase, self.target_lane = _CROSSING[-side], s.lane - side
        elif self.phase in _CROSSING.values() and settled:
            if self.counters.overtakes_aborted + self.counters.overtakes_completed < self.counters.overtakes_started:
                self.counters.overtakes_completed += 1
            self.phase, self.behavior = "lane_follow", KEEP if not s.occupancy.free_N else STEADY

    def _lane_clear(self, s: Surroundings, side: int) -> bool:
        """The lane on ``side`` (-1 right, +1 left) can be merged into: nobody close behind or closing in
        from behind, and the nearest car ahead far enough that the ego would not have to brake hard behind it."""
        if not 0 <= s.lane + side < self.n_lanes:
            return True
        cfg, half = self.config, s.lane_width_m / 2
        for t in _road_frame(s):
            if not _in_side_lane(t.y_m, half, side):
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

    def _closing_ok(self, s: Surroundings, side: int = 1, horizon_s: float = 3.0) -> bool:
        """No car behind in the lane on ``side`` (+1 left, -1 right) would reach the ego within ``horizon_s`` [s]."""
        half = s.lane_width_m / 2
        centres_m = (self.config.other_length_m + self.config.ego_length_m) / 2
        for t in _road_frame(s):
            if t.x_m < 0.0 and _in_side_lane(t.y_m, half, side) and t.vx_mps > 0.0:
                gap_m = -t.x_m - centres_m
                if gap_m < t.vx_mps * horizon_s:
                    return False
        return True

    def _side_lane_open(self, s: Surroundings, side: int, *, starting: bool) -> bool:
        """The lane on ``side`` (+1 left, -1 right) has room: when ``starting``, no car level with the
        ego within ``start_clearance_m``; always, no car ahead in it nearer than the keep-distance gap
        unless it pulls away."""
        cfg, half = self.config, s.lane_width_m / 2
        for t in _road_frame(s):
            if not _in_side_lane(t.y_m, half, side):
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
        key = (self.behavior, self.phase, self.target_lane)
        if self._target_of is s and self._target_key == key:  # the sensors saw nothing new: the same target
            target, close = self._target
        else:
            target, close = self._target = self._speed_target(s)
            self._target_of, self._target_key = s, key
        prev = s.ego_speed_mps if self._speed_cmd_mps is None else self._speed_cmd_mps
        if close and self.phase in _CROSSING.values():
            target = min(target, prev)  # no speeding up into a gap shorter than the keep-distance gap
        cmd = min(prev + cfg.accel_max_mps2 * dt_s, max(prev - cfg.decel_max_mps2 * dt_s, target))
        self._speed_cmd_mps = cmd
        return cmd

    def _speed_target(self, s: Surroundings) -> tuple[float, bool]:
        """The speed the law aims at in ``s`` [m/s], and whether a car ahead is nearer than the keep-distance
        gap: a function of ``s`` and the behavior, phase and target lane."""
        cfg = self.config
        target = cfg.cruise_mps
        crossing = self.phase in _CROSSING.values()
        # Lane-following: the car ahead in the lane. Crossing: the nearest car ahead in the ego's lane, in the
        # lane it is heading for and any other whose footprint its own still overlaps across the road, all
        # judged in the road frame.
        leaders = [_leader(s)]
        if crossing:
            leaders += [_leader(s, self.target_lane - s.lane), self._in_path(s)]
        close = False  # a car ahead nearer than the keep-distance gap
        if self.behavior in (KEEP, OVERTAKE) or self.phase != "lane_follow":
            for leader in leaders:
                if leader is None:
                    continue
                v_lead = max(0.0, s.ego_speed_mps + leader.vx_mps)
                gap_error_m = self._gap_m(leader) - self._desired_gap_m(s)
                close = close or gap_error_m < 0.0
                target = min(target, max(0.0, v_lead + cfg.k_gap_per_s * gap_error_m))
        return target, close

    def _in_path(self, s: Surroundings) -> Track | None:
        """The nearest car ahead whose footprint overlaps the ego's across the road (with a margin of
        ``lateral_margin_m``), in the road frame: the ego's footprint is widened by its heading."""
        cfg = self.config
        half_ego_m = cfg.ego_width_m / 2 * math.cos(s.heading_rad) + cfg.ego_length_m / 2 * abs(math.sin(s.heading_rad))
        reach_m = half_ego_m + cfg.other_width_m / 2 + cfg.lateral_margin_m
        ahead = [t for t in _road_frame(s) if t.x_m > 0.0 and abs(t.y_m - s.offset_in_lane_m) < reach_m]
        return min(ahead, key=lambda t: t.x_m, default=None)


_LAST_ROAD_FRAME: list[tuple[Surroundings, tuple[Track, ...]]] = []
"""The last surroundings :func:`_road_frame` turned, and its answer: the driver asks again for the same
(immutable) surroundings at each of its checks and in every step until the sensors see anew."""


def _road_frame(s: Surroundings) -> tuple[Track, ...]:
    """The tracks turned from the ego frame into the road's (x along the road, y across it, both from the
    ego's centre, then y measured from the centre of the ego's believed lane); velocities turned alike."""
    if _LAST_ROAD_FRAME and _LAST_ROAD_FRAME[0][0] is s:
        return _LAST_ROAD_FRAME[0][1]
    c, sn = math.cos(s.heading_rad), math.sin(s.heading_rad)
    turned = tuple(
        Track(
            id=t.id,
            x_m=c * t.x_m - sn * t.y_m,
            y_m=sn * t.x_m + c * t.y_m + s.offset_in_lane_m,
            vx_mps=c * t.vx_mps - sn * t.vy_mps,
            vy_mps=sn * t.vx_mps + c * t.vy_mps,
            age_s=t.age_s,
        )
        for t in s.tracks
    )
    _LAST_ROAD_FRAME[:] = [(s, turned)]
    return turned


def _leader(s: Surroundings, lanes_left: int = 0) -> Track | None:
    """The nearest perceived car ahead in the ego's current lane, or in the lane ``lanes_left`` to its left
    (negative: to its right), in the road frame (:func:`_road_frame`)."""
    half = s.lane_width_m / 2
    centre_m = lanes_left * s.lane_width_m
    ahead = [t for t in _road_frame(s) if t.x_m > 0.0 and abs(t.y_m - centre_m) < half]
    return min(ahead, key=lambda t: t.x_m, default=None)


def _in_side_lane(y_rel_m: float, half_m: float, side: int) -> bool:
    """Whether a lateral position relative to the ego's lane centre is in the lane on ``side`` (+1 left, -1 right)."""
    if side > 0:
        return half_m <= y_rel_m < 3 * half_m
    return -3 * half_m < y_rel_m <= -half_m


def _side_free(s: Surroundings, side: int) -> bool:
    """Nobody beside the ego in the lane on ``side`` (the paper's W region, or its mirror E)."""
    return s.occupancy.free_W if side > 0 else s.occupancy.free_E
