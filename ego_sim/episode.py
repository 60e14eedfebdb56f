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
    recorder.step(...)                     trace row, scores, crash and end checks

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

import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from ego_sim import seeding
from ego_sim.control import behavior
from ego_sim.control.lateral import LaneKeeper
from ego_sim.errors import EpisodeError, UserError
from ego_sim.observe import GroundTruthObserver, Observation, surroundings
from ego_sim.record import Recorder
from ego_sim.regions import RegionGeometry
from ego_sim.scenario import EGO_CRUISE_MPS, EGO_LENGTH_M, EGO_WIDTH_M, paper_scenario
from ego_sim.spec import BANDS, EpisodeResult, EpisodeSpec, check_band, check_config
from ego_sim.types import CameraSpec, Controls, EgoPose, LidarSpec, Occupancy, RoadGeometry, VehicleState

if TYPE_CHECKING:
    from ego_sim.policy import Limits, Policy
    from ego_sim.traffic import Traffic
    from ego_sim.video import VideoRecorder
    from ego_sim.world import World


class Observer(Protocol):
    def observe(self, time_s: float, pose: EgoPose, vehicles: Sequence[VehicleState]) -> Observation: ...


FIRST_DECISION_S = 1.0
"""When the policy is first consulted [s]; its action is the episode's chosen action."""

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


def _policy(rules: Path, limits: Limits | None = None) -> Policy:
    """The policy solved from ``rules``, once per process (campaign workers reuse it), refused
    unless the car can execute every one of its actions."""
    from ego_sim.policy import check_executable, solve

    path = Path(rules)
    key = (str(path.resolve()), path.stat().st_mtime if path.exists() else 0.0)
    if key not in _POLICIES:
        policy = solve(path, limits=limits)
        check_executable(policy.actions, behavior.BEHAVIORS, where=path)
        _POLICIES[key] = policy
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


def run_episode(
    spec: EpisodeSpec, *, progress: Callable[[float], None] | None = None, limits: Limits | None = None
) -> EpisodeResult:
    """Play one episode and report it. User mistakes raise UserError; anything else that fails
    inside the episode ends it with ``end_reason = "error: ..."`` (the result so far is kept).

    ``limits`` solves the rules file in a limited child process (``ego-sim run``); a campaign's
    workers pass none: their campaign solved the same file under limits before it started them.
    """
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
    policy = _policy(spec.rules, limits)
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

        spec = self.spec
        # Only cars near the ego matter to it; in dense traffic reading all ~200 costs more than SUMO's step.
        view_m = VIEW_RANGE_M if spec.kind == "density" else None
        with Traffic(
            ensure_net(), seed=spec.seed, step_length_s=spec.step_length_s, output_dir=spec.sumo_output_dir,
            view_range_m=view_m,
        ) as traffic:  # fmt: skip
            road = traffic.road
            start, cruise, scenario_ids = self._populate(traffic, road)
            world = World(road, ego_start=start, camera=self.camera_spec, lidar=self.lidar_spec)
            observer = self._observer(world, road)
            keeper = LaneKeeper(
                self.camera_spec, road.lane_width_m, world.car.wheelbase_m, n_lanes=road.n_lanes,
                lane=road.lane_of(start.y_m),
            )  # fmt: skip
            driver = behavior.Driver(self.policy.action, behavior.DriverConfig(cruise_mps=cruise), n_lanes=road.n_lanes)
            recorder = Recorder(
                self.result, road, self.geometry, sensors=spec.perception == "sensors", trace_path=spec.trace_path,
                start=start, first_behavior=driver.behavior,
            )  # fmt: skip
            video = self._video(world, observer, road)
            try:
                t, pose = self._loop(traffic, world, observer, keeper, driver, recorder, scenario_ids, video, progress)
            finally:
                for owner in (video, video.camera if video is not None else None, observer):
                    close = getattr(owner, "close", None)
                    if close is not None:
                        close()
            recorder.finish(t, pose, driver.counters, getattr(observer, "velocity_rmse_mps", lambda: None)())
        timings = {k: round(v, 6) for k, v in self.timer.seconds.items()}
        timings.update({f"perception.{k}": round(v, 6) for k, v in getattr(observer, "timings_s", {}).items()})
        self.result.timings_s = timings

    def _populate(self, traffic: Traffic, road: RoadGeometry) -> tuple[EgoPose, float, set[str]]:
        """Put the ego's twin and the other cars into SUMO: (ego start, cruise speed, scenario car ids)."""
        spec = self.spec
        if spec.kind == "paper":
            config = spec.config or ""
            scenario = paper_scenario(
                config, spec.band, road, seeding.stream(spec.seed, "scenario"), geometry=self.geometry,
                first_decision_s=FIRST_DECISION_S,
            )  # fmt: skip
            self.result.ideal_action = self.policy.action(Occupancy(**_free_from_config(config)).fluents())
            traffic.add_ego(scenario.ego_start)
            for car in scenario.cars:
                traffic.add_car(car.id, lane=car.lane, x_m=car.x_m, speed_mps=car.speed_mps, keep_lane=True)
            return scenario.ego_start, scenario.ego_cruise_mps, {car.id for car in scenario.cars}
        cruise = EGO_CRUISE_MPS[spec.band]
        start = EgoPose(
            road.x_start_m + DENSITY_EGO_START_M, road.lane_center_y_m[0], 0.0, cruise, 0.0, EGO_LENGTH_M, EGO_WIDTH_M
        )
        traffic.add_ego(start)
        density = float(spec.density_veh_per_km_per_lane or 0.0)
        traffic.add_flows(density, BANDS[spec.band], seeding.stream(spec.seed, "flows"))
        return start, cruise, set()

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
        recorder: Recorder,
        scenario_ids: set[str],
        video: VideoRecorder | None,
        progress: Callable[[float], None] | None,
    ) -> tuple[float, EgoPose]:
        """The step loop; returns the time reached [s] and the ego's last pose."""
        spec, timer, road = self.spec, self.timer, traffic.road
        dt = spec.step_length_s
        camera_period_s = 1.0 / self.camera_spec.rate_hz
        next_decision_s = FIRST_DECISION_S
        steer_rad, t, pose = 0.0, 0.0, world.ego_pose()
        for k in range(round(spec.duration_s / dt)):
            with timer(Stage.SUMO):
                vehicles = traffic.step()  # SUMO moves the other cars
                recorder.sumo(len(traffic.collisions()))
                lost = [(vid, why) for vid, why in traffic.lost_vehicles() if vid in scenario_ids]
            if lost:
                self.result.end_reason = f"sumo: vehicle {lost[0][0]} {lost[0][1]}"
                break
            with timer(Stage.SYNC):
                world.mirror(vehicles)  # ... and they appear in MuJoCo
            with timer(Stage.PERCEPTION):
                obs = observer.observe(t, pose, vehicles)  # sense + perceive, when a sensor is due
                keeper.predict(pose.speed_mps, dt)
                if obs.lanes_new:
                    keeper.observe(obs.lane_estimate)
                if obs.lanes_new or obs.cars_new or k == 0:
                    s = surroundings(
                        obs.tracks, lane=keeper.lane, offset_in_lane_m=keeper.offset_in_lane_m,
                        ego_speed_mps=pose.speed_mps, road=road, geometry=self.geometry,
                    )  # fmt: skip
            with timer(Stage.DECISION):
                if t + 1e-9 >= next_decision_s:  # the policy, when a decision is due
                    next_decision_s += 1.0 / spec.decision_hz
                    action = driver.decide(s)
                    if action is not None:
                        recorder.decision(action, s, pose, vehicles)
                command = driver.step(s, dt)  # the behavior FSM: speed and target lane
                if obs.lanes_new:
                    steer_rad = keeper.steer(command.target_lane, camera_period_s)  # eq. 8
            if video is not None and obs.lanes_new:
                caption = f"t={t:5.1f}s  {command.behavior} ({command.phase})  state {s.occupancy.config()}"
                video.add(obs, keeper.desired_lines(), pose, getattr(observer, "last_frame", None), caption)
            with timer(Stage.MUJOCO):
                world.step(Controls(command.speed_mps, steer_rad), dt)  # MuJoCo integrates the ego car
                pose = world.ego_pose()
            with timer(Stage.SYNC):
                traffic.move_ego(pose)  # SUMO's drivers see the ego
            t = (k + 1) * dt
            with timer(Stage.RECORD):
                end = recorder.step(t, pose, vehicles, command, steer_rad, s, obs, keeper.errors, world.ego_contacts())
            if end is not None:
                self.result.end_reason = end
                break
            if progress is not None and k % 20 == 0:
                progress(t)
        return t, pose


def _free_from_config(config: str) -> dict[str, bool]:
    letters = dict(zip(("N", "NW", "SW", "W"), config, strict=True))
    return {f"free_{r}": letters[r] == "T" for r in ("N", "NW", "W", "SW")}
