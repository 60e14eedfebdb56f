"""One co-simulated episode: the paper's pipeline in one short step loop.

Every SUMO step::

    vehicles = traffic.step()              SUMO moves the other cars
    world.mirror(vehicles)                 ... and they appear in MuJoCo
    obs = observer.observe(...)            sense + perceive (when a sensor is due)
    keeper.observe(lane lines)             believed lane and offset
    driver.decide(...)                     the policy, when a decision is due
    command = driver.step(...)             behavior FSM -> speed; keeper -> steering (eq. 8)
    world.step(controls, dt)               MuJoCo integrates the ego car
    traffic.move_ego(world.ego_pose())     SUMO's drivers see the ego
    record                                 trace row, crash and end checks

The *chosen action* of an episode (what the paper's protocol compares with
Table 1) is the action of the first decision, taken at ``first_decision_s``
after the start, once the sensors have had time to see and track the
scenario cars: the behavior the decision module commits to for the scenario.
Until then the ego holds steady motion in its lane; the scenario places the
cars so that they are in their regions' centres at that moment. Later
decisions (the scene changes as cars drift) are kept in the behavior
timeline.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from ego_sim import behavior, seeding
from ego_sim.errors import EpisodeError, UserError
from ego_sim.lateral import LaneKeeper
from ego_sim.observe import GroundTruthObserver, Observation, surroundings, true_surroundings
from ego_sim.regions import RegionGeometry
from ego_sim.scenario import EGO_CRUISE_MPS, EGO_LENGTH_M, EGO_WIDTH_M, paper_scenario
from ego_sim.spec import BANDS, EpisodeResult, EpisodeSpec, check_band, check_config
from ego_sim.types import (
    CameraSpec,
    Contact,
    Controls,
    EgoPose,
    LidarSpec,
    Occupancy,
    RoadGeometry,
    Track,
    VehicleState,
)

if TYPE_CHECKING:
    from ego_sim.policy import Policy
    from ego_sim.traffic import Traffic
    from ego_sim.video import VideoRecorder
    from ego_sim.world import World


class Observer(Protocol):
    def observe(self, time_s: float, pose: EgoPose, vehicles: Sequence[VehicleState]) -> Observation: ...


FIRST_DECISION_S = 1.0
"""When the policy is first consulted [s]; its action is the episode's chosen action."""

SETTLE_S = 5.0
"""Lane-keeping error is scored only on straight driving: at least this long after a lane change [s]."""

END_OF_ROAD_MARGIN_M = 40.0
"""The episode ends when the ego's centre is this close to the road's end [m]."""

VIEW_RANGE_M = 120.0
"""Density episodes read and mirror only the SUMO cars within this range of the ego [m] (lidar: 60 m)."""

DENSITY_EGO_START_M = 150.0
"""Where the ego starts in a density episode, from the road's start [m]."""


@dataclass(frozen=True, slots=True)
class Stage:
    """Names of the timed stages of a step (``EpisodeResult.timings_s``)."""

    SUMO = "sumo"
    SYNC = "sync"
    PERCEPTION = "perception"
    DECISION = "decision"
    MUJOCO = "mujoco"
    RECORD = "record"


_POLICIES: dict[tuple[str, float], Policy] = {}


def _policy(rules: Path) -> Policy:
    """The policy solved from ``rules``, once per process (campaign workers reuse it)."""
    from ego_sim.policy import solve

    path = Path(rules)
    key = (str(path.resolve()), path.stat().st_mtime if path.exists() else 0.0)
    if key not in _POLICIES:
        _POLICIES[key] = solve(path)
    return _POLICIES[key]


def check_spec(spec: EpisodeSpec) -> None:
    """Refuse impossible episode settings with a clear UserError."""
    if spec.kind == "paper":
        check_config(spec.config or "")
    elif spec.kind == "density":
        if spec.density_veh_per_km_per_lane is None or not spec.density_veh_per_km_per_lane > 0:
            raise UserError("a density episode needs a positive density", where="density_veh_per_km_per_lane")
    else:
        raise UserError(f"unknown episode kind {spec.kind!r}", where="kind", hint="use 'paper' or 'density'")
    check_band(spec.band)
    if not spec.duration_s > 0:
        raise UserError(f"duration must be positive, got {spec.duration_s} s", where="--duration")
    if not spec.step_length_s > 0:
        raise UserError(f"step length must be positive, got {spec.step_length_s} s", where="step_length_s")
    if not spec.decision_hz > 0:
        raise UserError(f"decision rate must be positive, got {spec.decision_hz} Hz", where="decision_hz")
    if spec.perception not in ("ground_truth", "sensors"):
        raise UserError(
            f"unknown perception mode {spec.perception!r}", where="--perception", hint="use ground_truth or sensors"
        )
    if not Path(spec.rules).is_file():
        raise UserError("rules file not found", where=spec.rules, hint="pass an existing MDP-ProbLog file")


def classify_crash(pose: EgoPose, contact: Contact, other: VehicleState | None) -> str:
    """``rear``: the ego's front runs into a car ahead; ``rear_struck``: a car runs into the ego's back;
    ``side``: lateral contact (typically during a lane change)."""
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


class _Timer:
    __slots__ = ("seconds",)

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - t0


def _trace_header(sensors: bool) -> list[str]:
    head = [
        "time_s", "x_m", "y_m", "heading_rad", "speed_mps", "lane", "behavior", "phase",
        "true_N", "true_NW", "true_SW", "true_W", "policy_state", "gap_ahead_m", "speed_cmd_mps", "steer_rad",
    ]  # fmt: skip
    if sensors:
        head += ["perceived_state", "e_rho_px", "e_theta_rad", "tracks"]
    return head


def _gap_and_ttc(pose: EgoPose, vehicles: Sequence[VehicleState], road: RoadGeometry) -> tuple[float, float]:
    """Bumper-to-bumper gap to the nearest car ahead in the ego's lane [m] and the time to collision [s]."""
    lane = road.lane_of(pose.y_m)
    best_gap, ttc = math.inf, math.inf
    for v in vehicles:
        if v.lane != lane or v.x_m <= pose.x_m:
            continue
        gap = v.x_m - pose.x_m - (v.length_m + pose.length_m) / 2
        if gap < best_gap:
            best_gap = gap
            closing = pose.speed_mps - v.speed_mps
            ttc = gap / closing if closing > 1e-6 else math.inf
    return best_gap, ttc


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else f"{x:.4f}"


def _tf(free: bool) -> str:
    return "T" if free else "F"


def run_episode(spec: EpisodeSpec, *, progress: Callable[[float], None] | None = None) -> EpisodeResult:
    """Play one episode and report it. User mistakes raise UserError; anything else that fails
    inside the episode ends it with ``end_reason = "error: ..."`` (the result so far is kept)."""
    check_spec(spec)
    wall0 = time.perf_counter()
    result = EpisodeResult(
        kind=spec.kind,
        seed=spec.seed,
        config=spec.config or "" if spec.kind == "paper" else "",
        band=spec.band,
        density_veh_per_km_per_lane=float(spec.density_veh_per_km_per_lane or 0.0),
        perception=spec.perception,
        labels=dict(spec.labels),
    )
    policy = _policy(spec.rules)
    try:
        _Episode(spec, policy, result).run(progress)
    except UserError:
        raise
    except EpisodeError as exc:
        result.end_reason = f"error: {exc}"
    except Exception as exc:  # anything else ends the episode with its reason recorded
        result.end_reason = f"error: {type(exc).__name__}: {exc}"
    result.wall_time_s = time.perf_counter() - wall0
    return result


class _Episode:
    def __init__(self, spec: EpisodeSpec, policy: Policy, result: EpisodeResult) -> None:
        self.spec = spec
        self.policy = policy
        self.result = result
        self.geometry = RegionGeometry()
        self.camera_spec = CameraSpec()
        self.lidar_spec = LidarSpec()
        self.timer = _Timer()

    def run(self, progress: Callable[[float], None] | None) -> None:
        from ego_sim.traffic import Traffic, ensure_net
        from ego_sim.world import World

        spec, result = self.spec, self.result
        dt = spec.step_length_s
        lookup: behavior.PolicyLookup = self.policy.action
        # Only cars near the ego matter to it; in dense traffic reading all ~200 costs more than SUMO's step.
        view_m = VIEW_RANGE_M if spec.kind == "density" else None
        with Traffic(
            ensure_net(), seed=spec.seed, step_length_s=dt, output_dir=spec.sumo_output_dir, view_range_m=view_m
        ) as traffic:
            road = traffic.road
            if spec.kind == "paper":
                scenario = paper_scenario(
                    spec.config or "", spec.band, road, seeding.stream(spec.seed, "scenario"), geometry=self.geometry,
                    first_decision_s=FIRST_DECISION_S,
                )  # fmt: skip
                ego_start, cruise = scenario.ego_start, scenario.ego_cruise_mps
                result.ideal_action = lookup(Occupancy(**_free_from_config(spec.config or "")).fluents())
                traffic.add_ego(ego_start)
                for car in scenario.cars:
                    traffic.add_car(car.id, lane=car.lane, x_m=car.x_m, speed_mps=car.speed_mps, keep_lane=True)
                scenario_ids = {car.id for car in scenario.cars}
            else:
                cruise = EGO_CRUISE_MPS[spec.band]
                ego_start = EgoPose(
                    road.x_start_m + DENSITY_EGO_START_M, road.lane_center_y_m[0], 0.0, cruise, 0.0,
                    EGO_LENGTH_M, EGO_WIDTH_M,
                )  # fmt: skip
                traffic.add_ego(ego_start)
                traffic.add_flows(
                    float(spec.density_veh_per_km_per_lane or 0.0), BANDS[spec.band], seeding.stream(spec.seed, "flows")
                )
                scenario_ids = set()
            world = World(road, ego_start=ego_start, camera=self.camera_spec, lidar=self.lidar_spec)
            observer = self._observer(world, road)
            keeper = LaneKeeper(
                self.camera_spec, road.lane_width_m, n_lanes=road.n_lanes, lane=max(road.lane_of(ego_start.y_m), 0)
            )
            driver = behavior.Driver(lookup, behavior.DriverConfig(cruise_mps=cruise), n_lanes=road.n_lanes)
            video = self._video(world, observer, road)
            try:
                self._loop(traffic, world, observer, keeper, driver, road, ego_start, scenario_ids, progress, video)
            finally:
                if video is not None:
                    video.close()
                for owner in (video.camera if video is not None else None, observer):
                    close = getattr(owner, "close", None)
                    if close is not None:
                        close()
            result.sumo_collisions = self._sumo_collisions
        c = driver.counters
        result.decisions = c.decisions
        result.overtakes_started, result.overtakes_completed = c.overtakes_started, c.overtakes_completed
        result.overtakes_aborted = c.overtakes_aborted
        result.timings_s = {k: round(v, 6) for k, v in self.timer.seconds.items()}
        for k, v in getattr(self, "_observer_timings", {}).items():
            result.timings_s[f"perception.{k}"] = round(v, 6)

    def _video(self, world: World, observer: Observer, road: RoadGeometry) -> VideoRecorder | None:
        if self.spec.video_path is None:
            return None
        from ego_sim.sensors.camera import Camera
        from ego_sim.video import VideoRecorder

        camera = getattr(observer, "camera", None)
        if camera is None:  # ground truth: a clean camera just for the video
            clean = dataclasses.replace(self.camera_spec, noise_std_frac=0.0)
            camera = Camera(world, clean, seeding.stream(0, "video"))
        return VideoRecorder(self.spec.video_path, camera, road, fps=self.camera_spec.rate_hz)

    def _observer(self, world: World, road: RoadGeometry) -> Observer:
        if self.spec.perception == "ground_truth":
            return GroundTruthObserver(road, self.camera_spec, self.camera_spec.rate_hz, self.lidar_spec.rate_hz)
        from ego_sim.observe_sensors import SensorObserver

        return SensorObserver(world, self.camera_spec, self.lidar_spec, self.spec.seed)

    def _loop(
        self,
        traffic: Traffic,
        world: World,
        observer: Observer,
        keeper: LaneKeeper,
        driver: behavior.Driver,
        road: RoadGeometry,
        ego_start: EgoPose,
        scenario_ids: set[str],
        progress: Callable[[float], None] | None,
        video: VideoRecorder | None,
    ) -> None:
        spec, result, timer = self.spec, self.result, self.timer
        dt = spec.step_length_s
        n_steps = round(spec.duration_s / dt)
        sensors = spec.perception == "sensors"
        trace_rows: list[list[object]] = []
        decision_period_s = 1.0 / spec.decision_hz
        next_decision_s = FIRST_DECISION_S
        steer_rad, last_state = 0.0, ""
        behavior_now, behavior_since = driver.behavior, 0.0
        result.timeline.append((0.0, driver.behavior))
        times = {b: 0.0 for b in behavior.BEHAVIORS}
        speed_sum, min_ttc = 0.0, math.inf
        occ_hits = occ_total = 0
        lane_err_sq, lane_err_n = 0.0, 0
        last_manoeuvre_s = -math.inf
        self._sumo_collisions = 0
        pose = world.ego_pose()
        t = 0.0
        for k in range(n_steps):
            with timer(Stage.SUMO):
                vehicles = traffic.step()
                lost = traffic.lost_vehicles()
                self._sumo_collisions += len(traffic.collisions())
            with timer(Stage.SYNC):
                world.mirror(vehicles)
            lost_scenario = [(vid, why) for vid, why in lost if vid in scenario_ids]
            if lost_scenario:
                vid, why = lost_scenario[0]
                result.end_reason = f"sumo: vehicle {vid} {why}"
                break
            with timer(Stage.PERCEPTION):
                obs: Observation = observer.observe(t, pose, vehicles)
                keeper.predict(pose.speed_mps, dt)
                if obs.lanes_new:
                    keeper.observe(obs.lane_estimate)
                if obs.lanes_new or obs.cars_new or k == 0:
                    s = surroundings(
                        obs.tracks, lane=keeper.lane, offset_in_lane_m=keeper.offset_in_lane_m,
                        ego_speed_mps=pose.speed_mps, road=road, geometry=self.geometry,
                    )  # fmt: skip
            with timer(Stage.DECISION):
                decided = None
                if t + 1e-9 >= next_decision_s:
                    next_decision_s += decision_period_s
                    decided = driver.decide(s)
                    if decided is not None:
                        last_state = s.occupancy.config()
                        if not result.chosen_action:
                            result.chosen_action = decided
                            result.correct = decided == result.ideal_action
                        if sensors:
                            truth = true_surroundings(pose, vehicles, road, self.geometry).occupancy
                            occ_total += 4
                            occ_hits += sum(a == b for a, b in zip(truth.config(), last_state, strict=True))
                command = driver.step(s, dt)
                if obs.lanes_new:
                    steer_rad = keeper.steer(command.target_lane, 1.0 / self.camera_spec.rate_hz)
            if video is not None and obs.lanes_new:
                frame = getattr(observer, "last_frame", None)
                video.add(
                    None if frame is None else frame.image, obs.lane_estimate, keeper.desired_lines(), pose,
                    obs.tracks, f"t={t:5.1f}s  {command.behavior} ({command.phase})  state {s.occupancy.config()}",
                )  # fmt: skip
            if command.behavior != behavior_now:
                times[behavior_now] += t - behavior_since
                behavior_now, behavior_since = command.behavior, t
                result.timeline.append((round(t, 3), command.behavior))
            with timer(Stage.MUJOCO):
                world.step(Controls(command.speed_mps, steer_rad), dt)
                pose = world.ego_pose()
                contacts = world.ego_contacts()
            with timer(Stage.SYNC):
                traffic.move_ego(pose)
            t = (k + 1) * dt
            with timer(Stage.RECORD):
                speed_sum += pose.speed_mps
                gap, ttc = _gap_and_ttc(pose, vehicles, road)
                min_ttc = min(min_ttc, ttc)
                true_lane = road.lane_of(pose.y_m)
                if command.phase != "lane_follow":
                    last_manoeuvre_s = t
                if sensors and true_lane >= 0 and t - last_manoeuvre_s >= SETTLE_S:
                    lane_err_sq += (pose.y_m - road.lane_center_y_m[true_lane]) ** 2
                    lane_err_n += 1
                if spec.trace_path is not None:
                    truth = true_surroundings(pose, vehicles, road, self.geometry).occupancy
                    row: list[object] = [
                        f"{t:.3f}", f"{pose.x_m:.4f}", f"{pose.y_m:.4f}", f"{pose.heading_rad:.5f}",
                        f"{pose.speed_mps:.4f}", true_lane, command.behavior, command.phase,
                        _tf(truth.free_N), _tf(truth.free_NW), _tf(truth.free_SW), _tf(truth.free_W),
                        last_state, _fmt(gap), f"{command.speed_mps:.4f}", f"{steer_rad:.5f}",
                    ]  # fmt: skip
                    if sensors:
                        e_rho, e_theta = keeper.errors
                        row += [s.occupancy.config(), _fmt(e_rho), _fmt(e_theta), _format_tracks(obs.tracks, pose)]
                    trace_rows.append(row)
            if contacts:
                others = {v.id: v for v in vehicles}
                first = contacts[0]
                result.crash = classify_crash(pose, first, others.get(first.other_id))
                result.crash_time_s = round(t, 3)
                result.crash_other = first.other_id
                result.end_reason = "crash"
                break
            if not road.right_edge_y_m <= pose.y_m <= road.left_edge_y_m:
                result.end_reason = "off_road"
                break
            if pose.x_m >= road.x_end_m - END_OF_ROAD_MARGIN_M:
                result.end_reason = "end_of_road"
                break
            if progress is not None and k % 20 == 0:
                progress(t)
        times[behavior_now] += t - behavior_since
        result.sim_time_s = round(t, 6)
        result.distance_m = pose.x_m - ego_start.x_m
        result.end_lane = road.lane_of(pose.y_m)
        if result.end_lane >= 0:
            result.end_offset_m = round(pose.y_m - road.lane_center_y_m[result.end_lane], 4)
        steps = max(round(t / dt), 1)
        result.mean_speed_mps = speed_sum / steps
        result.steady_motion_time_s = round(times[behavior.STEADY], 6)
        result.keep_distance_time_s = round(times[behavior.KEEP], 6)
        result.overtaking_time_s = round(times[behavior.OVERTAKE], 6)
        result.min_ttc_s = None if not math.isfinite(min_ttc) else round(min_ttc, 4)
        if sensors:
            result.occupancy_accuracy = occ_hits / occ_total if occ_total else None
            result.lane_offset_rms_m = math.sqrt(lane_err_sq / lane_err_n) if lane_err_n else None
            result.velocity_rmse_mps = getattr(observer, "velocity_rmse_mps", lambda: None)()
        self._observer_timings = getattr(observer, "timings_s", {})
        if spec.trace_path is not None:
            _write_trace(spec.trace_path, _trace_header(sensors), trace_rows)


def _format_tracks(tracks: Sequence[Track], pose: EgoPose) -> str:
    """``id:x:y:vx:vy`` per track (ego frame [m]; vx as absolute speed along the ego's axis [m/s])."""
    return ";".join(f"{t.id}:{t.x_m:.2f}:{t.y_m:.2f}:{t.vx_mps + pose.speed_mps:.2f}:{t.vy_mps:.2f}" for t in tracks)


def _free_from_config(config: str) -> dict[str, bool]:
    letters = dict(zip(("N", "NW", "SW", "W"), config, strict=True))
    return {f"free_{r}": letters[r] == "T" for r in ("N", "NW", "W", "SW")}


def _write_trace(path: Path, header: list[str], rows: list[list[object]]) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
