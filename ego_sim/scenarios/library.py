"""The scenario library: five scenes in which SUMO's cars brake, cut in and cut out at set moments.

In the style of the UN R157 (ALKS) test scenarios. The ego starts in the right
lane (0) at its band's cruise speed; every car here keeps its lane unless the
director moves it. Gaps are bumper to bumper along the road [m]; "time gap"
is a gap divided by the follower's speed [s]. Each kind says when its event
happens (its trigger) and what the cars do then.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ego_sim.scenarios import Car, Commands, Director, ScenarioParam, register
from ego_sim.types import Band, EgoPose, RoadGeometry, VehicleState

P = ScenarioParam

LANE_CHANGE_HOLD_S = 10.0
"""How long SUMO holds a lane-change request the director makes [s] (longer than any manoeuvre here)."""
CUT_IN_AT_S = 3.0
"""The cut-in car is placed so that, at constant speeds, it reaches its cut-in gap at this time [s]."""
CUT_OUT_AT_S = 6.0
"""The revealed car is placed so that, at constant speeds, the leader reaches the reveal gap at this time [s]."""
CUT_IN_SETTLE_DECEL_MPS2 = 2.0
"""After cutting in, the car slows to its band speed at this deceleration [m/s^2]."""


def gap_ahead_m(rear: EgoPose | VehicleState, front: VehicleState) -> float:
    """Bumper-to-bumper gap from ``rear``'s front to ``front``'s rear along the road [m]."""
    return front.x_m - front.length_m / 2 - (rear.x_m + rear.length_m / 2)


def _band_speed(band: Band, rng: np.random.Generator) -> float:
    return float(rng.uniform(*band.speed_mps))


# ----------------------------------------------------------------------------- cut_in


class _CutIn(Director):
    event = "lane change into the ego's lane"

    def __init__(self, time_gap_s: float, after_mps: float) -> None:
        super().__init__()
        self.time_gap_s, self.after_mps = time_gap_s, after_mps

    def trigger(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState]) -> bool:
        c = cars.get("cut_in")
        return c is not None and gap_ahead_m(ego, c) >= self.time_gap_s * max(ego.speed_mps, 1.0)

    def act(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState], traffic: Commands) -> None:
        traffic.change_lane("cut_in", 0, hold_s=LANE_CHANGE_HOLD_S, avoid_collision=True)
        self.brake("cut_in", t_s, cars["cut_in"].speed_mps, CUT_IN_SETTLE_DECEL_MPS2, self.after_mps)


@register(
    "cut_in",
    "a faster car in the left lane changes into the ego's lane ahead of it, then slows to its band speed",
    (
        P("time_gap_s", 1.0, 2.5, "s", "gap ahead of the ego when it starts to cut in, over the ego's speed"),
        P("speed_delta_mps", 1.0, 3.0, "m/s", "how much faster than the ego it drives until it cuts in"),
    ),
)
def cut_in(
    v: Mapping[str, float], band: Band, road: RoadGeometry, ego: EgoPose, rng: np.random.Generator
) -> tuple[tuple[Car, ...], Director]:
    speed = ego.speed_mps + v["speed_delta_mps"]
    gap_m = v["time_gap_s"] * ego.speed_mps
    # Centre to centre at the cut-in: half the ego, the gap, half the car; it gains speed_delta per second.
    x_m = ego.x_m + ego.length_m + gap_m - v["speed_delta_mps"] * CUT_IN_AT_S
    return (Car("cut_in", 1, x_m, speed),), _CutIn(v["time_gap_s"], _band_speed(band, rng))


# ----------------------------------------------------------------------------- cut_out


class _CutOut(Director):
    event = "the leader changes to the left lane"

    def __init__(self, reveal_gap_s: float) -> None:
        super().__init__()
        self.reveal_gap_s = reveal_gap_s

    def trigger(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState]) -> bool:
        a, b = cars.get("leader"), cars.get("revealed")
        return a is not None and b is not None and gap_ahead_m(a, b) <= self.reveal_gap_s * max(a.speed_mps, 1.0)

    def act(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState], traffic: Commands) -> None:
        traffic.change_lane("leader", 1, hold_s=LANE_CHANGE_HOLD_S, avoid_collision=True)


@register(
    "cut_out",
    "the car ahead, at the ego's speed, changes to the left lane and reveals a much slower or stopped car ahead",
    (
        P("revealed_speed_mps", 0.0, 2.0, "m/s", "speed of the revealed car (0: stopped)"),
        P("reveal_gap_s", 1.5, 3.0, "s", "the leader's gap to it when it moves out, over the leader's speed"),
        P("leader_gap_m", 28.0, 38.0, "m", "the leader's gap ahead of the ego at the start (beyond N)"),
    ),
)
def cut_out(
    v: Mapping[str, float], band: Band, road: RoadGeometry, ego: EgoPose, rng: np.random.Generator
) -> tuple[tuple[Car, ...], Director]:
    # The leader drives at the ego's speed, ahead of the N region: the ego follows it in steady motion
    # (an R157-style cut-out: the ego is not overtaking when the leader moves out).
    v_lead = ego.speed_mps
    v_rev = v["revealed_speed_mps"]
    length_m = ego.length_m
    x_lead = ego.x_m + length_m + v["leader_gap_m"]
    x_rev = x_lead + length_m + v["reveal_gap_s"] * v_lead + (v_lead - v_rev) * CUT_OUT_AT_S
    cars = (Car("leader", 0, x_lead, v_lead), Car("revealed", 0, x_rev, v_rev))
    return cars, _CutOut(v["reveal_gap_s"])


# ----------------------------------------------------------------------------- braking_leader


class _BrakingLeader(Director):
    event = "the leader brakes"

    def __init__(self, at_s: float, decel_mps2: float, final_mps: float) -> None:
        super().__init__()
        self.at_s, self.decel_mps2, self.final_mps = at_s, decel_mps2, final_mps

    def trigger(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState]) -> bool:
        return t_s >= self.at_s - 1e-9 and "leader" in cars

    def act(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState], traffic: Commands) -> None:
        self.brake("leader", t_s, cars["leader"].speed_mps, self.decel_mps2, self.final_mps)


@register(
    "braking_leader",
    "the car ahead (a car beside it in the left lane keeps the ego behind it) brakes hard to a stop or a lower speed",
    (
        P("brake_at_s", 5.0, 8.0, "s", "when the leader starts to brake"),
        P("decel_mps2", 2.0, 6.0, "m/s^2", "the leader's deceleration"),
        P("final_speed_mps", 0.0, 3.0, "m/s", "the speed it brakes to (0: a stop)"),
    ),
)
def braking_leader(
    v: Mapping[str, float], band: Band, road: RoadGeometry, ego: EgoPose, rng: np.random.Generator
) -> tuple[tuple[Car, ...], Director]:
    v_lead = _band_speed(band, rng)
    x_lead = ego.x_m + ego.length_m + 15.0
    # The companion drives beside the leader (the ego's NW region), so an overtake is never open.
    cars = (Car("leader", 0, x_lead, v_lead), Car("companion", 1, x_lead, v_lead))
    return cars, _BrakingLeader(v["brake_at_s"], v["decel_mps2"], v["final_speed_mps"])


# ----------------------------------------------------------------------------- slow_left


class _SlowLeft(Director):
    event = "the car ahead in the left lane brakes while the ego is beside the car it passes"

    def __init__(self, road: RoadGeometry, decel_mps2: float, slow_mps: float, beside_m: float) -> None:
        super().__init__()
        self.road, self.decel_mps2, self.slow_mps, self.beside_m = road, decel_mps2, slow_mps, beside_m

    def trigger(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState]) -> bool:
        passed = cars.get("passed")
        return (
            passed is not None
            and "ahead_left" in cars
            and self.road.lane_of(ego.y_m) == 1
            and abs(passed.x_m - ego.x_m) <= self.beside_m
        )

    def act(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState], traffic: Commands) -> None:
        self.brake("ahead_left", t_s, cars["ahead_left"].speed_mps, self.decel_mps2, self.slow_mps)


SLOW_LEFT_AHEAD_M = 45.0
"""Where the left-lane car starts ahead of the ego, centre to centre [m]: beyond the NW region (30 m), so
the policy sees the left lane free and overtakes."""


@register(
    "slow_left",
    "the ego overtakes; a car ahead in the left lane brakes while the ego is beside the car it passes",
    (
        P("decel_mps2", 2.0, 5.0, "m/s^2", "the left-lane car's deceleration"),
        P("slow_speed_mps", 1.0, 3.0, "m/s", "the speed it slows to"),
        P("passed_gap_m", 12.0, 20.0, "m", "the gap to the car the ego passes, at the start"),
    ),
)
def slow_left(
    v: Mapping[str, float], band: Band, road: RoadGeometry, ego: EgoPose, rng: np.random.Generator
) -> tuple[tuple[Car, ...], Director]:
    v_passed = _band_speed(band, rng)
    low, high = band.speed_mps
    v_left = float(rng.uniform(max(v_passed, low), high))  # not slower than the car it passes
    x_passed = ego.x_m + ego.length_m + v["passed_gap_m"]
    cars = (Car("passed", 0, x_passed, v_passed), Car("ahead_left", 1, ego.x_m + SLOW_LEFT_AHEAD_M, v_left))
    # "Beside": the ego's centre within a car length and a margin of the passed car's (the W region).
    return cars, _SlowLeft(road, v["decel_mps2"], v["slow_speed_mps"], beside_m=6.0)


# ----------------------------------------------------------------------------- merge_behind


class _MergeBehind(Director):
    event = "the car behind in the left lane speeds up"

    def __init__(self, closing_mps: float) -> None:
        super().__init__()
        self.closing_mps = closing_mps

    def trigger(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState]) -> bool:
        lead = cars.get("leader")
        return lead is not None and "fast" in cars and lead.x_m - ego.x_m <= PREPARE_AHEAD_M

    def act(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState], traffic: Commands) -> None:
        # Its own driver gets there at its acceleration (2.6 m/s^2) and keeps from driving into the ego
        # (braking at up to its decel, 4.5 m/s^2).
        traffic.set_desired_speed("fast", ego.speed_mps + self.closing_mps)


PREPARE_AHEAD_M = 40.0
"""The ego starts to prepare an overtake as the car ahead comes within this, centre to centre [m]: 10 m before
it enters the N region (30 m) and the paper's policy overtakes."""


@register(
    "merge_behind",
    "a car far behind in the left lane speeds up to close in fast as the ego comes up behind a slower car",
    (
        P("closing_speed_mps", 4.0, 8.0, "m/s", "how much faster than the ego the car behind drives then"),
        P("behind_m", 22.0, 35.0, "m", "its distance behind the ego at the start, centre to centre (beyond SW)"),
        P("leader_gap_m", 38.0, 45.0, "m", "the gap to the slower car ahead at the start (beyond N)"),
    ),
)
def merge_behind(
    v: Mapping[str, float], band: Band, road: RoadGeometry, ego: EgoPose, rng: np.random.Generator
) -> tuple[tuple[Car, ...], Director]:
    v_lead = _band_speed(band, rng)
    cars = (
        Car("leader", 0, ego.x_m + ego.length_m + v["leader_gap_m"], v_lead),
        # It first drives at the ego's speed, keeping its distance behind (outside the SW region, 20 m).
        Car("fast", 1, ego.x_m - v["behind_m"], ego.speed_mps),
    )
    return cars, _MergeBehind(v["closing_speed_mps"])
