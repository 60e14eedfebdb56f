"""What an episode keeps: its figures, its trace, and the checks that end it.

:class:`Recorder` is the last line of the step loop. Every step it scores the
ego against ground truth (gap to the car ahead, time to collision of its
footprint, braking and jerk, lane error on straight driving, behavior
times; see :mod:`ego_sim.safety`), writes a trace row when asked,
and says whether the episode is over: the ego's first crash (a MuJoCo
contact with another car), the ego off the road, or at the road's end. At
each decision it scores perceived against true occupancy. :meth:`finish`
fills the :class:`~ego_sim.result.EpisodeResult`.
"""

from __future__ import annotations

import csv
import math
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

from ego_sim.control import behavior
from ego_sim.control.behavior import Command
from ego_sim.observe import Observation, true_surroundings
from ego_sim.regions import RegionGeometry
from ego_sim.result import EpisodeResult
from ego_sim.safety import MotionMeter, crash_kind, footprint_ttc
from ego_sim.types import (
    CONFIG_REGIONS,
    Contact,
    CrashKind,
    EgoPose,
    RoadGeometry,
    SsmSummary,
    Surroundings,
    Track,
    VehicleState,
)

SETTLE_S = 5.0
"""Lane-keeping error is scored only on straight driving: at least this long after a lane change [s]."""

END_OF_ROAD_MARGIN_M = 40.0
"""The episode ends when the ego's centre is this close to the road's end [m]."""

STEADY_END_S = 3.0
"""``until = "manoeuvre_done"``: the episode ends once the ego has followed its lane (no lane change, no
overtake waiting to start) this long after its first decision, its speed within :data:`STEADY_BAND_MPS` [s]."""
STEADY_BAND_MPS = 0.3
"""Largest minus smallest speed over the last :data:`STEADY_END_S` that still counts as steady [m/s]."""

TRACE_HEADER = [
    "time_s", "x_m", "y_m", "heading_rad", "speed_mps", "lane", "behavior", "phase",
    *(f"true_{r}" for r in CONFIG_REGIONS), "policy_state", "gap_ahead_m", "speed_cmd_mps", "steer_rad",
]  # fmt: skip
TRACE_SENSOR_HEADER = ["perceived_state", "e_rho_px", "e_theta_rad", "tracks"]
DECISION_HEADER = [
    "time_s", "x_m", "y_m", "speed_mps", "lane", "true_state", "perceived_state", "true_action", "action", "agree",
    "wrong_regions",
]  # fmt: skip
"""The decision trace (:func:`decision_trace_path`): one row per decision. ``true_action`` is the policy's
action on ``true_state``, ``action`` its action on ``perceived_state`` (what the ego did); ``wrong_regions``
lists the regions perceived wrong, space-separated."""


# (true, perceived) letter of a region's fluent -> its confusion cell, "free" the positive.
_CELL = {("T", "T"): "tp", ("F", "T"): "fp", ("T", "F"): "fn", ("F", "F"): "tn"}


def decision_trace_path(trace_path: Path) -> Path:
    """The decision trace beside a per-step trace: ``t.csv`` -> ``t.decisions.csv``."""
    trace_path = Path(trace_path)
    return trace_path.with_name(f"{trace_path.stem}.decisions.csv")


def classify_crash(pose: EgoPose, contact: Contact, other: VehicleState | None) -> CrashKind:
    """``rear``: the ego's front runs into a car ahead; ``rear_struck``: a car runs into the ego's back;
    ``side``: lateral contact (typically during a lane change).

    From the two footprints (:func:`ego_sim.safety.crash_kind`); only when the other car's state is
    unknown, from where MuJoCo's contact point lies on the ego's footprint."""
    if other is not None:
        return crash_kind(pose, other)
    c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
    dx, dy = contact.x_m - pose.x_m, contact.y_m - pose.y_m
    along, across = c * dx + s * dy, -s * dx + c * dy
    front, side = pose.length_m / 2 - 0.4, pose.width_m / 2 - 0.25
    if abs(across) < side or other is None:
        if along >= front:
            return "rear"
        if along <= -front:
            return "rear_struck"
    return "side"


def gap_ahead(pose: EgoPose, vehicles: Sequence[VehicleState], road: RoadGeometry) -> float:
    """Bumper-to-bumper gap to the nearest car ahead in the lane under the ego's centre [m]."""
    lane = road.lane_of(pose.y_m)
    gaps = (
        v.x_m - pose.x_m - (v.length_m + pose.length_m) / 2 for v in vehicles if v.lane == lane and v.x_m > pose.x_m
    )
    return min(gaps, default=math.inf)


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.4f}"


def _format_tracks(tracks: Sequence[Track], pose: EgoPose) -> str:
    """``id:x:y:vx:vy`` per track (ego frame [m]; vx as absolute speed along the ego's axis [m/s])."""
    return ";".join(f"{t.id}:{t.x_m:.2f}:{t.y_m:.2f}:{t.vx_mps + pose.speed_mps:.2f}:{t.vy_mps:.2f}" for t in tracks)


class Recorder:
    """Scores, traces and ends one episode (see the module docstring)."""

    def __init__(
        self,
        result: EpisodeResult,
        road: RoadGeometry,
        geometry: RegionGeometry,
        *,
        sensors: bool,
        trace_path: Path | None,
        start: EgoPose,
        first_behavior: str,
        scenario_ids: Iterable[str] = (),
        policy: Callable[[Surroundings], str] | None = None,
        until: str = "duration",
        reference: Callable[[Surroundings], str] | None = None,
        ideal_from_truth: bool = False,
        model_state: Callable[[Surroundings], Mapping[str, bool]] | None = None,
    ) -> None:
        """``policy``: the episode's policy on given surroundings (its rules file's own fluents, whatever its
        vocabulary), every decision is scored against its action on the true surroundings;
        ``reference``: another policy every decision is scored against, on the true state; ``ideal_from_truth``:
        the ideal action is the policy's action on the true state at the first decision (library scenarios,
        whose scene is not built to match a configuration); ``model_state``: the deciding model's fluents on
        given surroundings (sensors: scored perceived against true, ``state_accuracy``)."""
        self.reference, self.ideal_from_truth = reference, ideal_from_truth
        self.result = result
        self.scenario_ids = frozenset(scenario_ids)
        self.policy = policy
        self.until = until
        self._following_since = math.inf  # since when the ego follows its lane, after the first decision [s]
        self._speeds: deque[tuple[float, float]] = deque()  # (t [s], speed [m/s]) over the last STEADY_END_S
        self.road = road
        # Where the ego leaves the road or reaches its end (the road's properties, read once: every step) [m].
        self._road_y_m = (road.right_edge_y_m, road.left_edge_y_m)
        self._end_x_m = road.x_end_m - END_OF_ROAD_MARGIN_M
        self.geometry = geometry
        self.sensors = sensors
        self.trace_path = trace_path
        self.start = start
        self._rows: list[list[object]] = []
        self._times = dict.fromkeys(behavior.BEHAVIORS, 0.0)
        self._behavior, self._since = first_behavior, 0.0
        result.timeline.append((0.0, first_behavior))
        self._policy_state = ""
        self._speed_sum, self._steps, self._min_ttc = 0.0, 0, math.inf
        self._motion = MotionMeter(0.0, start.speed_mps)
        self._occ_hits = [0] * len(CONFIG_REGIONS)
        self._occ_decisions = 0
        self.model_state = model_state
        self._state_hits, self._state_total = 0, 0
        self._lane_sq, self._lane_n = 0.0, 0
        self._last_manoeuvre_s = -math.inf
        self._sumo_collisions = 0
        self._decision_rows: list[list[object]] = []

    def sumo(self, collisions: int, lost: Iterable[tuple[str, str]]) -> bool:
        """SUMO's last step: how many collisions it reported among its own cars, and the cars it lost
        (id, why). Returns True, with the end reason set, when it lost a scenario car."""
        self._sumo_collisions += collisions
        gone = next(((vid, why) for vid, why in lost if vid in self.scenario_ids), None)
        if gone is not None:
            self.result.end_reason = f"sumo: vehicle {gone[0]} {gone[1]}"
        return gone is not None

    def decision(
        self,
        t: float,
        action: str | None,
        s: Surroundings,
        pose: EgoPose,
        vehicles: Sequence[VehicleState],
        true_tracks: Sequence[Track] | None = None,
    ) -> None:
        """The policy was consulted at ``t`` [s] on the perceived ``s`` and answered ``action`` (None: the
        driver did not consult it). ``true_tracks``: ``to_ego_frame(pose, vehicles)`` if the caller has them
        (ground truth that saw the cars at this step).

        Scores it against ground truth: the policy's action on the true state
        (agreement), and each region's fluent perceived against true (the
        confusion counts; a region wrong at a disagreeing decision is one of
        its causes).
        """
        if action is None:
            return
        r = self.result
        self._policy_state = s.occupancy.config()
        true_s = true_surroundings(pose, vehicles, self.road, self.geometry, true_tracks)
        true_occupancy = true_s.occupancy
        truth = true_occupancy.config()
        true_action = self.policy(true_s) if self.policy is not None else ""
        if not r.chosen_action:  # the first decision is the episode's chosen action
            if self.ideal_from_truth:
                r.ideal_action = true_action
            r.chosen_action = action
            r.correct = action == r.ideal_action
            self._following_since = t
        if self.reference is not None:
            wanted = self.reference(true_s)
            r.reference_action = r.reference_action or wanted
            r.reference_decisions += 1
            r.reference_agreeing += action == wanted
        agree = action == true_action
        r.decisions_agreeing += int(agree)
        wrong = []
        for region, true_free, seen_free in zip(CONFIG_REGIONS, truth, self._policy_state, strict=True):
            key = f"free_{region}_{_CELL[true_free, seen_free]}"
            setattr(r, key, getattr(r, key) + 1)
            if true_free != seen_free:
                wrong.append(region)
                if not agree:
                    key = f"disagreements_{region}"
                    setattr(r, key, getattr(r, key) + 1)
        if self.trace_path is not None:
            row: list[object] = [
                f"{t:.3f}", f"{pose.x_m:.4f}", f"{pose.y_m:.4f}", f"{pose.speed_mps:.4f}", self.road.lane_of(pose.y_m),
                truth, self._policy_state, true_action, action, int(agree), " ".join(wrong),
            ]  # fmt: skip
            self._decision_rows.append(row)
        if self.sensors:
            self._occ_decisions += 1
            for i, (a, b) in enumerate(zip(truth, self._policy_state, strict=True)):
                self._occ_hits[i] += a == b
            if self.model_state is not None:  # the deciding model's own fluents, perceived against true
                perceived = self.model_state(s)
                true = self.model_state(true_s)
                self._state_hits += sum(perceived[k] == v for k, v in true.items())
                self._state_total += len(true)

    def step(
        self,
        t: float,
        pose: EgoPose,
        vehicles: Sequence[VehicleState],
        command: Command,
        steer_rad: float,
        s: Surroundings,
        obs: Observation,
        errors: tuple[float, float],
        contacts: Sequence[Contact],
    ) -> bool:
        """Record the state after the step that ended at ``t`` [s]; returns True, with the result's
        ``end_reason`` set, when the episode ends here."""
        road, r = self.road, self.result
        if command.behavior != self._behavior:
            self._times[self._behavior] += t - self._since
            self._behavior, self._since = command.behavior, t
            r.timeline.append((round(t, 3), command.behavior))
        self._steps += 1
        self._speed_sum += pose.speed_mps
        self._min_ttc = min(self._min_ttc, footprint_ttc(pose, vehicles))
        self._motion.step(t, pose.speed_mps)
        if self.until == "manoeuvre_done":
            if command.phase != "lane_follow":
                self._following_since = t  # only after the first decision does the ego leave lane_follow
            self._speeds.append((t, pose.speed_mps))
            while self._speeds[0][0] < t - STEADY_END_S - 1e-9:
                self._speeds.popleft()
        lane = road.lane_of(pose.y_m)
        if command.phase not in behavior.LANE_FOLLOWING:
            self._last_manoeuvre_s = t
        if self.sensors and lane >= 0 and t - self._last_manoeuvre_s >= SETTLE_S:
            self._lane_sq += (pose.y_m - road.lane_center_y_m[lane]) ** 2
            self._lane_n += 1
        if self.trace_path is not None:
            truth = true_surroundings(pose, vehicles, road, self.geometry).occupancy
            row: list[object] = [
                f"{t:.3f}", f"{pose.x_m:.4f}", f"{pose.y_m:.4f}", f"{pose.heading_rad:.5f}", f"{pose.speed_mps:.4f}",
                lane, command.behavior, command.phase, *truth.config(),
                self._policy_state, _fmt(gap_ahead(pose, vehicles, road)), f"{command.speed_mps:.4f}",
                f"{steer_rad:.5f}",
            ]  # fmt: skip
            if self.sensors:
                row += [s.occupancy.config(), _fmt(errors[0]), _fmt(errors[1]), _format_tracks(obs.tracks, pose)]
            self._rows.append(row)
        end = self._end(t, pose, vehicles, contacts)
        if end is not None:
            r.end_reason = end
        return end is not None

    def _end(
        self, t: float, pose: EgoPose, vehicles: Sequence[VehicleState], contacts: Sequence[Contact]
    ) -> str | None:
        """Why the episode ends after the step that ended at ``t`` [s], if it does."""
        if contacts:
            r = self.result
            first = contacts[0]
            others = {v.id: v for v in vehicles}
            r.crash = classify_crash(pose, first, others.get(first.other_id))
            r.crash_time_s, r.crash_other = round(t, 3), first.other_id
            return "crash"
        right_m, left_m = self._road_y_m
        if not right_m <= pose.y_m <= left_m:
            return "off_road"
        if pose.x_m >= self._end_x_m:
            return "end_of_road"
        if self.until == "manoeuvre_done" and self._manoeuvre_done(t):
            return "manoeuvre_done"
        return None

    def _manoeuvre_done(self, t: float) -> bool:
        """The committed manoeuvre is over: lane-following for STEADY_END_S since the first decision or the
        last lane change or wait, at a steady speed."""
        if t - self._following_since < STEADY_END_S - 1e-9:
            return False
        speeds = [v for _, v in self._speeds]
        return max(speeds) - min(speeds) <= STEADY_BAND_MPS

    def ssm(self, summary: SsmSummary) -> None:
        """SUMO's surrogate safety measures of the run (read once SUMO has closed)."""
        r = self.result
        r.min_ttc_s = None if summary.min_ttc_s is None else round(summary.min_ttc_s, 4)
        r.max_drac_mps2 = None if summary.max_drac_mps2 is None else round(summary.max_drac_mps2, 4)
        r.min_pet_s = None if summary.min_pet_s is None else round(summary.min_pet_s, 4)
        r.conflicts = summary.conflicts

    def finish(self, t: float, pose: EgoPose, counters: behavior.Counters, velocity_rmse_mps: float | None) -> None:
        """Fill the result's figures; write the trace."""
        r, road = self.result, self.road
        self._times[self._behavior] += t - self._since
        r.sim_time_s = round(t, 6)
        r.distance_m = pose.x_m - self.start.x_m
        r.end_lane = road.lane_of(pose.y_m)
        if r.end_lane >= 0:
            r.end_offset_m = round(pose.y_m - road.lane_center_y_m[r.end_lane], 4)
        r.mean_speed_mps = self._speed_sum / max(self._steps, 1)
        r.steady_motion_time_s = round(self._times[behavior.STEADY], 6)
        r.keep_distance_time_s = round(self._times[behavior.KEEP], 6)
        r.overtaking_time_s = round(self._times[behavior.OVERTAKE], 6)
        r.min_ttc_footprint_s = None if not math.isfinite(self._min_ttc) else round(self._min_ttc, 4)
        r.max_decel_mps2 = round(self._motion.max_decel_mps2, 4)
        r.hard_brakes = self._motion.hard_brakes
        r.max_jerk_mps3 = round(self._motion.max_jerk_mps3, 4)
        r.sumo_collisions = self._sumo_collisions
        r.decisions = counters.decisions
        r.overtakes_started, r.overtakes_completed = counters.overtakes_started, counters.overtakes_completed
        r.overtakes_aborted = counters.overtakes_aborted
        if self.sensors:
            if self._occ_decisions:
                n = self._occ_decisions
                r.occupancy_accuracy = sum(self._occ_hits) / (len(CONFIG_REGIONS) * n)
                for region, hits in zip(CONFIG_REGIONS, self._occ_hits, strict=True):
                    setattr(r, f"occupancy_accuracy_{region}", hits / n)
            r.state_accuracy = self._state_hits / self._state_total if self._state_total else None
            r.lane_offset_rms_m = math.sqrt(self._lane_sq / self._lane_n) if self._lane_n else None
            r.velocity_rmse_mps = velocity_rmse_mps
        if self.trace_path is not None:
            path = Path(self.trace_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            with path.open("w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow(TRACE_HEADER + (TRACE_SENSOR_HEADER if self.sensors else []))
                writer.writerows(self._rows)
            with decision_trace_path(path).open("w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow(DECISION_HEADER)
                writer.writerows(self._decision_rows)
