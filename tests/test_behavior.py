"""The behavior FSM on hand-made surroundings, with the paper's policy solved from rules/driving.pl."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import pytest

from ego_sim import regions
from ego_sim.control import behavior
from ego_sim.control.behavior import Driver, DriverConfig, paper_decider
from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import Policy, solve
from ego_sim.types import Occupancy, Surroundings, Track

LANE_M = 3.2
EGO_MPS = 13.0


@pytest.fixture(scope="module")
def policy() -> Policy:
    return solve(DEFAULT_RULES)


def _around(tracks: Sequence[Track], *, lane: int = 0, offset_m: float = 0.0, **free: bool) -> Surroundings:
    return Surroundings(Occupancy(**free), tracks, EGO_MPS, lane, offset_m, LANE_M)


LEADER = Track(id=1, x_m=20.0, y_m=0.0, vx_mps=-6.0, vy_mps=0.0, age_s=2.0)  # 7 m/s, in the ego's lane
# A car behind in the left lane, 15 m back at 20 m/s: it reaches the ego in about 1.5 s.
CLOSING = Track(id=2, x_m=-15.0, y_m=LANE_M, vx_mps=7.0, vy_mps=0.0, age_s=2.0)


def test_overtake_starts_when_the_left_lane_is_safe(policy: Policy) -> None:
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS))
    s = _around([LEADER], free_N=False)  # FTTT: Table 1 says overtake
    assert d.decide(s) == behavior.OVERTAKE
    command = d.step(s, 0.05)
    assert (command.behavior, command.phase, command.target_lane) == (behavior.OVERTAKE, "change_left", 1)
    assert d.counters.overtakes_started == 1


def test_overtake_waits_in_lane_for_a_car_closing_behind_left(policy: Policy) -> None:
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS))
    waiting = _around([LEADER, CLOSING], free_N=False, free_SW=False)  # FTFT: Table 1 says overtake
    for _ in range(5):  # decisions at 10 Hz, steps at 20 Hz
        assert d.decide(waiting) == behavior.OVERTAKE
        for _ in range(2):
            command = d.step(waiting, 0.05)
            assert (command.behavior, command.phase, command.target_lane) == (behavior.OVERTAKE, "prepare", 0)
    assert d.counters.overtakes_started == 0
    assert command.speed_mps < EGO_MPS  # keeping distance behind the slower car meanwhile
    # The car goes by; while it is ahead-left (NW) the policy says keep distance ...
    beside_ahead = dataclasses.replace(CLOSING, x_m=12.0)
    assert d.decide(_around([LEADER, beside_ahead], free_N=False, free_NW=False)) == behavior.KEEP
    assert (d.behavior, d.phase) == (behavior.KEEP, "lane_follow")
    # ... and once it is gone, overtake, now at once.
    gone = dataclasses.replace(CLOSING, x_m=45.0)
    assert d.decide(_around([LEADER, gone], free_N=False)) == behavior.OVERTAKE
    assert d.step(_around([LEADER, gone], free_N=False), 0.05).phase == "change_left"
    assert d.counters.overtakes_started == 1


def test_policy_calls_a_waiting_overtake_off(policy: Policy) -> None:
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS))
    d.decide(_around([LEADER, CLOSING], free_N=False, free_SW=False))
    d.step(_around([LEADER, CLOSING], free_N=False, free_SW=False), 0.05)
    assert d.phase == "prepare"
    assert d.decide(_around([], free_N=True)) == behavior.STEADY  # TTTT: the car ahead turned off
    assert (d.behavior, d.phase) == (behavior.STEADY, "lane_follow")
    assert d.counters.overtakes_started == 0


def _crossing(policy: Policy) -> Driver:
    """A driver that has just started to change to the left lane behind LEADER (FTTT)."""
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS))
    s = _around([LEADER], free_N=False)
    d.decide(s)
    d.step(s, 0.05)
    assert d.phase == "change_left"
    return d


def test_abort_when_the_left_lane_fills_while_crossing(policy: Policy) -> None:
    d = _crossing(policy)
    # Half-way across, still believed in lane 0, a car appears beside in the left lane.
    beside = Track(id=3, x_m=0.5, y_m=LANE_M - 1.0, vx_mps=0.0, vy_mps=0.0, age_s=0.5)
    command = d.step(_around([LEADER, beside], offset_m=1.0, free_N=False, free_W=False), 0.05)
    assert (command.phase, command.target_lane) == ("change_right", 0)
    assert d.counters.overtakes_aborted == 1
    d.step(_around([LEADER, beside], free_N=False, free_W=False), 0.05)  # back, centred
    assert d.phase == "lane_follow"
    assert (d.counters.overtakes_started, d.counters.overtakes_completed) == (1, 0)


def test_the_policy_is_not_consulted_while_changing_lanes(policy: Policy) -> None:
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS))
    s = _around([LEADER], free_N=False)
    d.decide(s)
    d.step(s, 0.05)
    assert d.decide(_around([], offset_m=1.0)) is None
    assert d.counters.decisions == 1


def test_an_action_no_behavior_carries_out_is_not_driven_as_keep_distance() -> None:
    """(ego_sim.rulebook.load refuses such a policy before an episode starts; tests/test_policy_sandbox.py.)"""
    d = Driver(paper_decider(lambda state: "dance"), DriverConfig(cruise_mps=EGO_MPS))
    with pytest.raises(ValueError, match="'dance' \\('dance'\\), which no behavior carries out"):
        d.decide(_around([LEADER], free_N=False))
    assert (d.behavior, d.phase) == (behavior.STEADY, "lane_follow")


def _seen(tracks: Sequence[Track], *, offset_m: float = 0.0) -> Surroundings:
    """Surroundings whose occupancy is the regions' own verdict on the tracks (as ground truth gives it)."""
    xy = np.array([[t.x_m, t.y_m + offset_m] for t in tracks]).reshape(-1, 2)
    occupancy = regions.occupancy(xy, LANE_M, regions.RegionGeometry(), right_lane_exists=False)
    return Surroundings(occupancy, tracks, EGO_MPS, 0, offset_m, LANE_M)


def test_a_same_speed_car_on_the_w_sw_border_does_not_make_the_ego_start_and_abort(policy: Policy) -> None:
    # A left-lane car at the ego's speed drifting +-0.2 m about the W/SW border (6 m behind), 5 s of
    # decisions at 10 Hz and steps at 20 Hz: before the start margin, it started and aborted about once a
    # second (the border case of issue 9).
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS))
    for k in range(50):
        border = Track(id=4, x_m=-6.0 + 0.2 * (-1) ** k, y_m=LANE_M, vx_mps=0.0, vy_mps=0.0, age_s=2.0)
        s = _seen([LEADER, border])
        d.decide(s)
        for _ in range(2):
            d.step(s, 0.05)
    assert (d.counters.overtakes_started, d.counters.overtakes_aborted) == (0, 0)
    assert (d.behavior, d.phase) == (behavior.OVERTAKE, "prepare")
    # Once the car has dropped back beyond the margin, the overtake starts.
    far = Track(id=4, x_m=-8.5, y_m=LANE_M, vx_mps=0.0, vy_mps=0.0, age_s=2.0)
    d.decide(_seen([LEADER, far]))
    assert d.phase == "change_left"


def test_the_crossing_watches_the_left_lane_ahead_and_aborts_for_a_short_gap(policy: Policy) -> None:
    d = _crossing(policy)
    # Half-way across, a slower car ahead-left 10 m bumper to bumper (keep-distance gap: 4 + 1 s * 13 m/s).
    slow_left = Track(id=5, x_m=14.5, y_m=LANE_M - 1.0, vx_mps=-3.0, vy_mps=0.0, age_s=0.5)
    command = d.step(_around([LEADER, slow_left], offset_m=1.0, free_N=False, free_NW=False), 0.05)
    assert (command.phase, command.target_lane) == ("change_right", 0)
    assert d.counters.overtakes_aborted == 1


def test_the_crossing_does_not_accelerate_towards_a_slower_car_ahead_left(policy: Policy) -> None:
    # The leader in the ego's lane is far; in the left lane a slower car 25 m ahead bumper to bumper
    # (more than the 17 m keep-distance gap, so the change goes on) sets the speed while crossing.
    far_leader = dataclasses.replace(LEADER, x_m=60.0)
    ahead_left = Track(id=6, x_m=29.5, y_m=LANE_M, vx_mps=-4.0, vy_mps=0.0, age_s=2.0)
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS + 3.0))
    s = _around([far_leader, ahead_left], free_N=False)
    d.decide(s)
    speeds = [d.step(_around([far_leader, ahead_left], offset_m=0.5, free_N=False), 0.05).speed_mps for _ in range(10)]
    assert d.phase == "change_left"
    # Gap law on the car ahead-left: 9 + 0.6 * (25 - 17) = 13.8 m/s, above the ego's 13 but below the cruise.
    assert max(speeds) <= 13.8 + 1e-9


def _fixed(action: str, manoeuvre: str) -> behavior.Decide:
    """A policy that always answers the same."""
    return lambda s: (action, manoeuvre)


def test_change_right_from_the_middle_lane_of_three() -> None:
    d = Driver(_fixed("go_right", "change_right"), DriverConfig(cruise_mps=EGO_MPS), n_lanes=3, target_lane=1)
    assert d.decide(_around([], lane=1)) == "go_right"
    command = d.step(_around([], lane=1), 0.05)
    assert (command.behavior, command.phase, command.target_lane) == ("change_right", "change_right", 0)
    d.step(_around([], lane=0, offset_m=0.1), 0.05)  # arrived, centred: lane-following in the new lane
    assert (d.phase, d.behavior, d.target_lane) == ("lane_follow", behavior.STEADY, 0)
    assert d.counters.overtakes_started == 0


def test_change_right_waits_for_the_right_lane_and_aborts_when_it_fills() -> None:
    d = Driver(_fixed("go_right", "change_right"), DriverConfig(cruise_mps=EGO_MPS), n_lanes=3, target_lane=1)
    beside = Track(id=3, x_m=1.0, y_m=-LANE_M, vx_mps=0.0, vy_mps=0.0, age_s=1.0)
    d.decide(_around([beside], lane=1, free_E=False))
    assert (d.phase, d.target_lane) == ("prepare", 1)  # a car beside on the right: wait
    closing = Track(id=4, x_m=-15.0, y_m=-LANE_M, vx_mps=7.0, vy_mps=0.0, age_s=1.0)
    d.decide(_around([closing], lane=1, free_SE=False))
    assert d.phase == "prepare"  # one closing in from behind on the right: wait
    d.decide(_around([], lane=1))
    assert (d.phase, d.target_lane) == ("change_right", 0)
    command = d.step(_around([beside], lane=1, offset_m=-1.0, free_E=False), 0.05)
    assert (command.phase, command.target_lane) == ("change_left", 1)  # back to the middle lane
    d.step(_around([beside], lane=1, free_E=False), 0.05)
    assert d.phase == "lane_follow"


def test_change_left_from_the_middle_lane_and_none_beyond_the_leftmost() -> None:
    d = Driver(_fixed("go_left", "change_left"), DriverConfig(cruise_mps=EGO_MPS), n_lanes=3, target_lane=1)
    d.decide(_around([], lane=1))
    assert (d.phase, d.target_lane) == ("change_left", 2)
    d.step(_around([], lane=2), 0.05)
    assert (d.phase, d.target_lane) == ("lane_follow", 2)
    d.decide(_around([], lane=2))  # there is no lane on the left of the leftmost: keep a safe gap
    assert (d.behavior, d.phase, d.target_lane) == (behavior.KEEP, "lane_follow", 2)


def test_overtaking_from_the_middle_lane_comes_back_to_it() -> None:
    d = Driver(_fixed("overtaking", "overtaking"), DriverConfig(cruise_mps=EGO_MPS), n_lanes=3, target_lane=1)
    d.decide(_around([LEADER], lane=1, free_N=False))
    assert (d.phase, d.target_lane) == ("change_left", 2)
    d.step(_around([], lane=2), 0.05)
    assert d.phase == "pass"
    passed = Track(id=1, x_m=-30.0, y_m=-LANE_M, vx_mps=-6.0, vy_mps=0.0, age_s=3.0)
    command = d.step(_around([passed], lane=2), 0.05)
    assert (command.phase, command.target_lane) == ("change_right", 1)
    d.step(_around([], lane=1), 0.05)
    assert (d.phase, d.target_lane, d.counters.overtakes_completed) == ("lane_follow", 1, 1)


@pytest.mark.parametrize(("lane", "side", "target"), [(0, "change_left", 1), (1, "change_right", 0)])
def test_change_lane_goes_to_the_other_lane_of_two(lane: int, side: str, target: int) -> None:
    d = Driver(_fixed("change_lane", "change_lane"), DriverConfig(cruise_mps=EGO_MPS), target_lane=lane)
    assert d.decide(_around([], lane=lane)) == "change_lane"
    assert (d.behavior, d.phase, d.target_lane) == (side, side, target)


def test_change_right_needs_the_start_margin_beside_too() -> None:
    # A right-lane car level with the ego, 7 m behind: outside the E region (free_E), inside the 8 m start
    # margin. The mirror of the W/SW border case: wait, then go once it has dropped beyond the margin.
    d = Driver(_fixed("go_right", "change_right"), DriverConfig(cruise_mps=EGO_MPS), n_lanes=3, target_lane=1)
    level = Track(id=3, x_m=-7.0, y_m=-LANE_M, vx_mps=0.0, vy_mps=0.0, age_s=1.0)
    d.decide(_around([level], lane=1))
    assert (d.phase, d.target_lane) == ("prepare", 1)
    d.decide(_around([dataclasses.replace(level, x_m=-8.5)], lane=1))
    assert (d.phase, d.target_lane) == ("change_right", 0)


def test_without_guards_a_change_right_starts_at_once_and_never_aborts() -> None:
    d = Driver(
        _fixed("go_right", "change_right"), DriverConfig(cruise_mps=EGO_MPS), n_lanes=3, target_lane=1, guards=False
    )
    beside = Track(id=3, x_m=1.0, y_m=-LANE_M, vx_mps=0.0, vy_mps=0.0, age_s=1.0)
    d.decide(_around([beside], lane=1, free_E=False))
    assert (d.phase, d.target_lane) == ("change_right", 0)  # guards on, it would wait (test above)
    d.step(_around([beside], lane=1, offset_m=-1.0, free_E=False), 0.05)
    assert (d.phase, d.target_lane) == ("change_right", 0)


def _turned(track_id: int, along_m: float, across_m: float, v_rel_mps: float, heading_rad: float) -> Track:
    """A track seen from an ego whose heading is ``heading_rad`` off the road's [rad], for a car at
    ``along_m`` [m] ahead and ``across_m`` [m] to the left of the ego's centre along the road, driving
    ``v_rel_mps`` [m/s] faster than the ego along it (the lidar's frame turns with the ego)."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return Track(
        id=track_id,
        x_m=float(c * along_m + s * across_m),
        y_m=float(-s * along_m + c * across_m),
        vx_mps=float(c * v_rel_mps),
        vy_mps=float(-s * v_rel_mps),
        age_s=2.0,
    )


def _crossing_speeds(
    policy: Policy, tracks: Sequence[Track], *, lane: int, offset_m: float, heading_rad: float
) -> list[float]:
    """Speed commands over 0.5 s of a lane change to the left under way, in these surroundings."""
    d = _crossing(policy)
    s = dataclasses.replace(_around(tracks, lane=lane, offset_m=offset_m), heading_rad=heading_rad)
    speeds = [d.step(s, 0.05).speed_mps for _ in range(10)]
    assert (d.phase, d.target_lane) == ("change_left", 1)
    return speeds


def test_the_crossing_judges_the_car_ahead_in_the_road_frame(policy: Policy) -> None:
    # Turned 0.13 rad to the left, 1 m left of its lane's centre: a stopped car 18 m ahead in that lane shows
    # 3.3 m to the right in the ego frame, outside both lanes' bands there (the cut_out conflicts: the ego
    # kept 8 m/s 12 m behind it, TTC 2.1 s). In the road frame it is dead ahead: brake.
    heading = 0.13
    stopped = _turned(7, 18.0, -1.0, -EGO_MPS, heading)
    assert stopped.y_m + 1.0 < -LANE_M / 2  # the ego-frame view puts it out of the lane
    speeds = _crossing_speeds(policy, [stopped], lane=0, offset_m=1.0, heading_rad=heading)
    assert speeds[-1] < EGO_MPS - 2.0  # braking (it accelerated to the cruise speed before)


def test_the_crossing_keeps_the_car_in_the_lane_it_leaves_while_its_footprint_overlaps_it(policy: Policy) -> None:
    # The ego's centre is 0.2 m into the left lane (believed lane 1, 1.4 m right of its centre), heading
    # 0.12 rad left: its right side still covers the lane it leaves, in which a stopped car is 15 m ahead,
    # 1.8 m to its right along the road. Only that lane's car is in its way: brake, not speed up.
    heading = 0.12
    stopped = _turned(8, 15.0, -(LANE_M - 1.4), -EGO_MPS, heading)
    speeds = _crossing_speeds(policy, [stopped], lane=1, offset_m=-1.4, heading_rad=heading)
    assert speeds[-1] < EGO_MPS - 2.0


def test_the_crossing_speeds_up_once_its_footprint_has_left_that_lane(policy: Policy) -> None:
    # Well into the left lane (0.5 m right of its centre, straight): the stopped car in the right lane is
    # 2.7 m to the right, clear of the ego's footprint by more than the margin: it limits nothing.
    stopped = _turned(8, 15.0, -(LANE_M - 0.5), -EGO_MPS, 0.0)
    speeds = _crossing_speeds(policy, [stopped], lane=1, offset_m=-0.5, heading_rad=0.0)
    assert speeds == sorted(speeds)
    assert speeds[-1] == EGO_MPS  # back up to the cruise speed


def test_speed_commands_are_the_same_for_held_and_fresh_surroundings(policy: Policy) -> None:
    """The step loop hands the driver the same surroundings object until the sensors see anew; the driver
    must answer as it does for an equal, new object, also when its manoeuvre changes in between."""
    held, fresh = (Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS)) for _ in range(2))
    s = _around([LEADER], free_N=False)  # FTTT: overtake, at once
    commands: list[tuple[behavior.Command, behavior.Command]] = []
    for k in range(60):
        if k in (0, 20):  # a decision: steady motion first (ignoring the leader), then overtake
            pick = (lambda _: (behavior.STEADY, behavior.STEADY)) if k == 0 else paper_decider(policy.action)
            held.policy = fresh.policy = pick
            held.decide(s)
            fresh.decide(dataclasses.replace(s))
        commands.append((held.step(s, 0.05), fresh.step(dataclasses.replace(s), 0.05)))
    assert all(a == b for a, b in commands)
    assert {a.phase for a, _ in commands} >= {"lane_follow", "change_left"}
    assert commands[19][0].speed_mps == EGO_MPS
    assert commands[25][0].speed_mps < EGO_MPS
