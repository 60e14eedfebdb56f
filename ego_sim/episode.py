"""One co-simulated episode: the paper's pipeline (its Fig. 1) in one short step loop.

Every SUMO step (:meth:`_Episode._loop`)::

    vehicles = traffic.step()              SUMO moves the other cars
    world.mirror(vehicles)                 ... and they appear in MuJoCo
    obs = observer.observe(...)            sense + perceive (when a sensor is due)
    s = believed lane + surroundings       lane keeper's position, the regions around it
    driver.decide(s)                       the policy, when a decision is due
    command = driver.step(s)               behavior FSM -> speed; keeper -> steering (eq. 8)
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
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from ego_sim import seeding, states, vtypes
from ego_sim.clock import Rate
from ego_sim.control import behavior
from ego_sim.control.behavior import Command
from ego_sim.control.lateral import LaneKeeper
from ego_sim.control.sumo_driver import SumoDriver
from ego_sim.errors import EpisodeError, UserError
from ego_sim.observe import GroundTruthObserver, Observation, Observer, surroundings
from ego_sim.record import Recorder
from ego_sim.regions import RegionGeometry
from ego_sim.result import EpisodeResult
from ego_sim.rulebook import Rulebook
from ego_sim.scenario import ego_start, paper_scenario
from ego_sim.scenarios import Director
from ego_sim.spec import BUILTIN_POLICIES, EpisodeSpec, LaneRules, default_net, flag_or_name, road_net
from ego_sim.traffic.flows import EgoStart
from ego_sim.types import CameraSpec, Controls, EgoPose, LidarSpec, Occupancy, RoadGeometry, Surroundings
from ego_sim.validate import check_spec
from ego_sim.vocabulary import PAPER

if TYPE_CHECKING:
    from ego_sim.observe_sensors import SensorObserver
    from ego_sim.policy import Limits
    from ego_sim.sensors.camera import Camera
    from ego_sim.traffic import Traffic
    from ego_sim.video import VideoRecorder
    from ego_sim.world import CarParams, World


FIRST_DECISION_S = 1.0
"""When the policy is first consulted [s]; its action is the episode's chosen action."""

VIEW_RANGE_M = 120.0
"""Density episodes read and mirror only the SUMO cars within this range of the ego [m] (lidar: 60 m)."""

EGO_START_M = 80.0
"""Where the ego starts in a paper or library scene, from the road's start [m]."""

SCENARIO_LANE_CHANGE_S = 3.0
"""How long a lane change of a library scenario's car takes (SUMO's ``--lanechange.duration``) [s]."""

DENSITY_EGO_START_M = 150.0
"""Where the ego starts in a density episode, from the road's start [m]."""


class Stage:
    """Names of the timed stages of a step (``EpisodeResult.timings_s``)."""

    SUMO = "sumo"
    SYNC = "sync"
    PERCEPTION = "perception"
    DECISION = "decision"
    CONTROL = "control"
    MUJOCO = "mujoco"
    RECORD = "record"


_RULEBOOKS: dict[tuple[object, ...], Rulebook] = {}


def rules_by_lane(rules: Path | LaneRules) -> dict[int | None, Path]:
    """An episode's ``rules`` field as the rulebook reads it: ``{None: FILE}`` or ``{lane: FILE}``."""
    return {None: Path(rules)} if isinstance(rules, Path | str) else {lane: Path(f) for lane, f in rules}


def rulebook_of(spec: EpisodeSpec, limits: Limits | None = None) -> Rulebook:
    """The models of ``spec``'s road, solved once per process (campaign workers reuse them) and refused
    unless the simulator can drive them (:func:`ego_sim.rulebook.load`). ``limits``: solve each in a
    limited child process."""
    # --policy FILE drives instead of --rules; a built-in's episodes still name --rules (a state's vocabulary).
    files = rules_by_lane(spec.rules if spec.policy is None or spec.policy in BUILTIN_POLICIES else Path(spec.policy))
    vocab = None if spec.vocabulary is None else Path(spec.vocabulary)
    return _rulebook(files, vocab, spec.lanes, spec.gamma, limits)


def _rulebook(
    files: dict[int | None, Path], vocab: Path | None, n_lanes: int, gamma: float, limits: Limits | None
) -> Rulebook:
    from ego_sim import rulebook

    # The path as given too: the models and their messages name the files as the user wrote them.
    stamp = tuple(
        (lane, str(f), str(f.resolve()), f.stat().st_mtime if f.exists() else 0.0) for lane, f in files.items()
    )
    vocab_stamp = None if vocab is None else (str(vocab.resolve()), vocab.stat().st_mtime if vocab.exists() else 0.0)
    beside = tuple(
        (f.with_suffix(".toml").stat().st_mtime if f.with_suffix(".toml").exists() else 0.0) for f in files.values()
    )
    key = (stamp, vocab_stamp, beside, n_lanes, gamma)
    if key not in _RULEBOOKS:
        _RULEBOOKS[key] = rulebook.load(
            files, n_lanes, vocabulary=vocab, gamma=gamma, limits=limits, where=flag_or_name("rules")
        )
    return _RULEBOOKS[key]


def solved_rulebooks() -> dict[tuple[object, ...], Rulebook]:
    """The rulebooks this process has solved, keyed by their files (path, modification time) and settings:
    for a campaign's worker processes to adopt (:func:`adopt_rulebooks`) instead of solving them again."""
    return dict(_RULEBOOKS)


def adopt_rulebooks(books: Mapping[tuple[object, ...], Rulebook]) -> None:
    """Use ``books`` (another process's :func:`solved_rulebooks`) for episodes on the same files and
    settings; a file changed since has another key and is solved anew."""
    for key, book in books.items():
        _RULEBOOKS.setdefault(key, book)


def reference_rulebook(spec: EpisodeSpec, limits: Limits | None = None) -> Rulebook | None:
    """The model every decision is scored against (``spec.reference``, its vocabulary beside it), or None."""
    if spec.reference is None:
        return None
    return _rulebook({None: Path(spec.reference)}, None, spec.lanes, spec.gamma, limits)


def builtin_policy(spec: EpisodeSpec) -> PolicyLookup | None:
    """The built-in comparison policy an episode drives with (``spec.policy``), or None when a rules file
    decides. The ``sumo`` built-in answers nothing (SUMO drives)."""
    from ego_sim.policy import builtin

    if spec.policy in builtin.CONSTANT:
        return builtin.constant(spec.policy)
    if spec.policy == "sumo":
        return builtin.ConstantPolicy("sumo", "")
    return None


class PolicyLookup(Protocol):
    """What an episode asks of a built-in policy: its action on the paper's fluents."""

    def action(self, fluents: Mapping[str, bool]) -> str: ...


class _Timer:
    """Wall time per stage: :meth:`start` a lap, then :meth:`lap` gives the time since to a stage and starts
    the next (a tenth of a context manager's cost, which was 5 % of a ground-truth step)."""

    __slots__ = ("_t0", "seconds")

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def start(self) -> None:
        self._t0 = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        seconds = self.seconds
        seconds[stage] = seconds.get(stage, 0.0) + now - self._t0
        self._t0 = now


class Reuse:
    """What a process keeps from one episode to the next (a campaign worker's): the MuJoCo world,
    compiled once for a road, camera, lidar and ego car and reset to each episode's start
    (:meth:`World.reset`), and the sensors on it with their GL context
    (:meth:`SensorObserver.restart`). Each episode then starts from what a new world and new
    sensors would give it, bit for bit. An episode that fails drops everything (:meth:`close`):
    the next one builds afresh.
    """

    def __init__(self) -> None:
        self._world: World | None = None
        self._world_key: tuple[object, ...] = ()
        self._observer: SensorObserver | None = None
        self._observer_key: tuple[object, ...] = ()

    def world(
        self, road: RoadGeometry, start: EgoPose, camera: CameraSpec, lidar: LidarSpec, car: CarParams, visuals: bool
    ) -> World:
        """The world for an episode on ``road`` with the ego at ``start``: the last one reset, or a new one.
        A world with its ``visuals`` also serves an episode that needs none (its physics is the same bits)."""
        from ego_sim.world import World

        key = (road, camera, lidar, car)
        kept = self._world
        if kept is not None and self._world_key == key and (kept.visuals or not visuals):
            kept.reset(start)
            return kept
        self.close()
        self._world = World(road, ego_start=start, camera=camera, lidar=lidar, car=car, visuals=visuals)
        self._world_key = key
        return self._world

    def sensors(
        self, world: World, camera: CameraSpec, lidar: LidarSpec, seed: int, car: vtypes.VehicleType
    ) -> SensorObserver:
        """Sensors and perception on ``world`` drawing from ``seed``: the last ones restarted, or new ones."""
        from ego_sim.observe_sensors import SensorObserver

        key = (world, camera, lidar, car)
        if self._observer is not None and self._observer_key == key:
            self._observer.restart(seed)
            return self._observer
        self.close_sensors()
        self._observer = SensorObserver(world, camera, lidar, seed, car=car)
        self._observer_key = key
        return self._observer

    def close_sensors(self) -> None:
        """Free the kept sensors' GL context (before another camera opens one: MuJoCo renders garbage from
        a second context while one is open)."""
        observer, self._observer, self._observer_key = self._observer, None, ()
        if observer is not None:
            observer.close()

    def close(self) -> None:
        """Forget the world and free the sensors."""
        self.close_sensors()
        self._world, self._world_key = None, ()


def run_episode(
    spec: EpisodeSpec,
    *,
    progress: Callable[[float], None] | None = None,
    limits: Limits | None = None,
    reuse: Reuse | None = None,
) -> EpisodeResult:
    """Play one episode and report it. User mistakes raise UserError before it starts; anything else
    that fails inside the episode ends it with ``end_reason = "error: ..."`` (the result so far is kept).

    ``limits`` solves the rules file in a limited child process (``ego-sim run``); a campaign's
    workers pass none: their campaign solved the same file under limits before it started them.
    ``reuse``: the world and sensors kept from this process's last episode (a campaign worker's);
    it keeps this episode's in turn, unless the episode failed.
    """
    spec = check_spec(spec)
    wall0 = time.perf_counter()
    result = EpisodeResult.of(spec)
    builtin = builtin_policy(spec)
    # A built-in decides on the paper's fluents; a state scene is still placed from the rules file's vocabulary.
    book = rulebook_of(spec, limits) if builtin is None or spec.kind == "state" else None
    finished = False
    try:
        _Episode(spec, book, builtin, result, reuse).run(progress)
        finished = True
    except UserError:
        raise
    except EpisodeError as exc:
        result.end_reason = f"error: {exc}"
    except Exception as exc:  # anything else ends the episode with its reason recorded
        result.end_reason = f"error: {type(exc).__name__}: {exc}"
    finally:
        if reuse is not None and not finished:  # whatever it left half done is not the next episode's start
            reuse.close()
    result.wall_time_s = time.perf_counter() - wall0
    return result


@dataclass(slots=True)
class _Parts:
    """What the step loop drives, one of each per episode."""

    traffic: Traffic
    world: World
    observer: Observer
    keeper: LaneKeeper
    driver: behavior.Driver | SumoDriver
    recorder: Recorder
    video: VideoRecorder | None = None
    director: Director | None = None


class _Episode:
    def __init__(
        self,
        spec: EpisodeSpec,
        book: Rulebook | None,
        builtin: PolicyLookup | None,
        result: EpisodeResult,
        reuse: Reuse | None = None,
    ) -> None:
        self.spec = spec
        self.reuse = reuse
        self.book, self.builtin = book, builtin
        self._builtin_decide = None if builtin is None else behavior.paper_decider(builtin.action)
        self.result = result
        self.geometry = RegionGeometry()
        self.camera_spec = CameraSpec(rate_hz=spec.camera_hz, noise_std_frac=spec.camera_noise_std_frac)
        self.lidar_spec = LidarSpec(rate_hz=spec.lidar_hz, noise_std_m=spec.lidar_noise_std_m)
        net_dir = Path(spec.net).parent
        self.car, self.ego = vtypes.car(net_dir), vtypes.ego(net_dir)
        self.timer = _Timer()
        self.video_camera: Camera | None = None
        self.director: Director | None = None

    def run(self, progress: Callable[[float], None] | None) -> None:
        from ego_sim.traffic import Traffic, ensure_net
        from ego_sim.world import CarParams, World

        spec = self.spec
        net = self._net(ensure_net)
        # Only cars near the ego matter to it; in dense traffic reading all ~200 costs more than SUMO's step.
        view_m = VIEW_RANGE_M if spec.kind == "density" else None
        # Library scenarios' cars change lanes over SCENARIO_LANE_CHANGE_S unless the spec says how long,
        # so the tracker sees them move across.
        lc_s = spec.lane_change_duration_s or (SCENARIO_LANE_CHANGE_S if spec.kind == "scenarios" else 0.0)
        with Traffic(
            net, seed=spec.seed, step_length_s=spec.step_length_s, output_dir=spec.sumo_output_dir, view_range_m=view_m,
            lane_change_duration_s=lc_s,
        ) as traffic:  # fmt: skip
            road = traffic.road
            if road.n_lanes != spec.lanes:
                raise UserError(
                    f"the net has {road.n_lanes} lanes, the episode asks for {spec.lanes}",
                    where=flag_or_name("lanes"),
                    hint="give --lanes the net's number of lanes",
                )
            start, scenario_ids = self._populate(traffic, road)
            car = CarParams(length_m=self.ego.length_m, width_m=self.ego.width_m)
            # Ground truth renders nothing but a video: its world needs no paint.
            visuals = spec.perception != "ground_truth" or spec.video_path is not None
            if self.reuse is None:
                world = World(
                    road, ego_start=start, camera=self.camera_spec, lidar=self.lidar_spec, car=car, visuals=visuals
                )
            else:
                world = self.reuse.world(road, start, self.camera_spec, self.lidar_spec, car, visuals)
            observer = self._observer(world, road)
            config = behavior.DriverConfig(
                cruise_mps=spec.band.ego_cruise_mps, other_length_m=self.car.length_m, ego_length_m=self.ego.length_m
            )
            driver: behavior.Driver | SumoDriver
            if spec.policy == "sumo":
                traffic.release_ego(spec.band.ego_cruise_mps)
                driver = SumoDriver(
                    traffic.ego_twin_state, lambda: world.ego_pose().x_m, road.lane_center_y_m,
                    ego_length_m=self.ego.length_m, other_length_m=self.car.length_m, start_lane=spec.lane,
                )  # fmt: skip
            else:
                driver = behavior.Driver(
                    self._decide, config, n_lanes=road.n_lanes, target_lane=spec.lane, guards=spec.guards == "on"
                )
            reference_book = reference_rulebook(spec)
            reference = None if reference_book is None else lambda s: reference_book.decide(s)[0]
            recorder = Recorder(
                self.result, road, self.geometry, sensors=spec.perception == "sensors", trace_path=spec.trace_path,
                start=start, first_behavior=driver.behavior, scenario_ids=scenario_ids,
                policy=lambda s: self._decide(s)[0], until=spec.until, reference=reference,
                ideal_from_truth=spec.kind == "scenarios",
                model_state=self._model_state if spec.kind == "state" and self.builtin is None else None,
            )  # fmt: skip
            keeper = LaneKeeper(
                self.camera_spec, road.lane_width_m, world.car.wheelbase_m, n_lanes=road.n_lanes,
                lane=road.lane_of(start.y_m),
            )  # fmt: skip
            parts = _Parts(traffic, world, observer, keeper, driver, recorder, director=self.director)
            try:
                parts.video = self._video(world, observer, road)
                t, pose = self._loop(parts, progress)
            finally:
                if parts.video is not None:
                    parts.video.close()
                if self.video_camera is not None:  # the clean camera made for a ground-truth video
                    self.video_camera.close()
                if self.reuse is None:  # else kept for the next episode (closed there if this one failed)
                    observer.close()
            recorder.finish(t, pose, driver.counters, observer.velocity_rmse_mps())
            if self.director is not None:
                self.result.event_time_s = self.director.event_s
        recorder.ssm(traffic.ssm())  # SUMO writes its SSM output when it closes
        timings = {k: round(v, 6) for k, v in self.timer.seconds.items()}
        timings.update({f"perception.{k}": round(v, 6) for k, v in observer.timings_s.items()})
        self.result.timings_s = timings

    def _net(self, ensure_net: Callable[..., Path]) -> Path:
        """The net the episode drives on: ``net`` (for the project's road, the one of ``lanes`` lanes), or a
        road of ``road_length_m`` built from the sources."""
        from ego_sim.traffic.net import road_of_length

        spec = self.spec
        if spec.road_length_m is not None:
            return road_of_length(spec.road_length_m, lanes=spec.lanes)
        if Path(spec.net).resolve() == default_net().resolve():
            return ensure_net(net_dir=Path(spec.net).parent, lanes=spec.lanes)
        return road_net(spec)

    def _loop(self, p: _Parts, progress: Callable[[float], None] | None) -> tuple[float, EgoPose]:
        """The step loop (the paper's Fig. 1); returns the time reached [s] and the ego's last pose."""
        dt, timer = self.spec.step_length_s, self.timer
        decisions = Rate(self.spec.decision_hz, next_s=FIRST_DECISION_S)
        camera_period_s = 1.0 / self.camera_spec.rate_hz
        t, pose, steer_rad, s = 0.0, p.world.ego_pose(), 0.0, None
        ground_truth = isinstance(p.observer, GroundTruthObserver)
        for k in range(round(self.spec.duration_s / dt)):
            timer.start()
            vehicles = p.traffic.step()  # SUMO moves the other cars
            if p.recorder.sumo(len(p.traffic.collisions()), p.traffic.lost_vehicles()):
                timer.lap(Stage.SUMO)
                break  # it lost a scenario car
            if p.director is not None:  # the scenario's cars brake, cut in, ... at its moments
                p.director.update(p.traffic.time_s, pose, {v.id: v for v in vehicles}, p.traffic)
            timer.lap(Stage.SUMO)
            p.world.mirror(vehicles)  # ... and they appear in MuJoCo
            timer.lap(Stage.SYNC)
            obs = p.observer.observe(t, pose, vehicles)  # sense + perceive, when a sensor is due
            s = self._believe(p, obs, pose, s)  # the believed lane and the regions around it
            timer.lap(Stage.PERCEPTION)
            if decisions.due(t):  # the policy, when a decision is due
                # Ground truth that saw the cars at this step has their exact tracks: the recorder's truth.
                truth = obs.tracks if ground_truth and obs.cars_new else None
                p.recorder.decision(t, p.driver.decide(s), s, pose, vehicles, truth)
            timer.lap(Stage.DECISION)
            command = p.driver.step(s, dt)  # the behavior FSM: speed and target lane
            if obs.lanes_new:
                steer_rad = p.keeper.steer(command.target_lane, camera_period_s)  # eq. 8
            timer.lap(Stage.CONTROL)
            if p.video is not None and obs.lanes_new:
                self._film(p.video, p, t, obs, command, s, pose)
                timer.start()
            p.world.step(Controls(command.speed_mps, steer_rad), dt)  # MuJoCo integrates the ego car
            pose, contacts = p.world.ego_pose(), p.world.ego_contacts()
            timer.lap(Stage.MUJOCO)
            p.traffic.move_ego(pose)  # SUMO's drivers see the ego
            timer.lap(Stage.SYNC)
            t = (k + 1) * dt
            if p.recorder.step(t, pose, vehicles, command, steer_rad, s, obs, p.keeper.errors, contacts):
                timer.lap(Stage.RECORD)
                break  # a crash, off the road, or at its end
            timer.lap(Stage.RECORD)
            if progress is not None and k % 20 == 0:
                progress(t)
        return t, pose

    def _believe(self, p: _Parts, obs: Observation, pose: EgoPose, last: Surroundings | None) -> Surroundings:
        """Dead-reckon the lane keeper's position, correct it with new lane lines, and place the regions
        around the lane it believes (again only when a sensor fired)."""
        p.keeper.predict(pose.speed_mps, self.spec.step_length_s)
        if obs.lanes_new:
            p.keeper.observe(obs.lane_estimate)
        if last is not None and not (obs.lanes_new or obs.cars_new):
            return last
        return surroundings(
            obs.tracks, lane=p.keeper.lane, offset_in_lane_m=p.keeper.offset_in_lane_m, ego_speed_mps=pose.speed_mps,
            road=p.traffic.road, geometry=self.geometry, heading_rad=p.keeper.heading_err_rad,
        )  # fmt: skip

    def _film(
        self, video: VideoRecorder, p: _Parts, t: float, obs: Observation, command: Command, s: Surroundings,
        pose: EgoPose,
    ) -> None:  # fmt: skip
        caption = f"t={t:5.1f}s  {command.behavior} ({command.phase})  state {s.occupancy.config()}"
        video.add(obs, p.keeper.desired_lines(), pose, p.observer.last_frame, caption)

    def _populate(self, traffic: Traffic, road: RoadGeometry) -> tuple[EgoPose, set[str]]:
        """Put the ego's twin and the other cars into SUMO: (ego start, scenario car ids)."""
        spec = self.spec
        if spec.kind == "scenarios":
            return self._populate_library(traffic, road)
        if spec.kind in ("paper", "state"):
            rng = seeding.stream(spec.seed, "scenario")
            vocabulary = PAPER if self.book is None else self.book.model(spec.lane).vocabulary
            state = self._state()
            if spec.kind == "paper" and spec.lane == 0 and vocabulary.fluents == PAPER.fluents:
                scenario = paper_scenario(
                    spec.config or "", spec.band, road, rng, geometry=self.geometry,
                    first_decision_s=FIRST_DECISION_S, ego_type=self.ego, placement=spec.placement,
                )  # fmt: skip
            else:
                scenario = states.place(
                    vocabulary, state, spec.band, road, rng, lane=spec.lane,
                    first_decision_s=FIRST_DECISION_S, ego_type=self.ego, where=flag_or_name("state"),
                )  # fmt: skip
            self.result.ideal_action = self._ideal(state)
            self.result.placed_state = states.state_text(state)
            traffic.add_ego(scenario.ego_start)
            for car in scenario.cars:
                traffic.add_car(car.id, lane=car.lane, x_m=car.x_m, speed_mps=car.speed_mps, keep_lane=True)
            return scenario.ego_start, {car.id for car in scenario.cars}
        cruise = spec.band.ego_cruise_mps
        start = ego_start(road, spec.lane, road.x_start_m + DENSITY_EGO_START_M, cruise, self.ego)
        traffic.add_ego(start)
        density = float(spec.density_veh_per_km_per_lane or 0.0)
        # Until its first decision the ego holds steady motion, blind to the car ahead: it starts no faster
        # than lets it stop behind that car after that time (the speed SUMO would insert it at, made safe).
        blind = EgoStart(blind_s=FIRST_DECISION_S, accel_mps2=behavior.DriverConfig(cruise).accel_max_mps2)
        speed_mps = traffic.add_flows(density, spec.band.speed_mps, seeding.stream(spec.seed, "flows"), ego_start=blind)
        return dataclasses.replace(start, speed_mps=cruise if speed_mps is None else speed_mps), set()

    def _populate_library(self, traffic: Traffic, road: RoadGeometry) -> tuple[EgoPose, set[str]]:
        """A library scenario (:mod:`ego_sim.scenarios`): the ego as in the paper's scenes, the scenario's cars."""
        from ego_sim import scenarios

        spec = self.spec
        kind = scenarios.get(spec.scenario or "")
        start = ego_start(road, 0, road.x_start_m + EGO_START_M, spec.band.ego_cruise_mps, self.ego)
        rng = seeding.stream(spec.seed, "scenario")
        plan = kind.build(scenarios.ranges_for(kind.name, spec.params), spec.band, road, start, rng)
        traffic.add_ego(start)
        for car in plan.cars:
            traffic.add_car(car.id, lane=car.lane, x_m=car.x_m, speed_mps=car.speed_mps, keep_lane=True)
        self.director = plan.director
        return start, {car.id for car in plan.cars}

    def _book(self) -> Rulebook:
        """The rules files that drive (``run_episode`` loads them whenever no built-in policy drives)."""
        if self.book is None:
            raise EpisodeError("no rules file was loaded for an episode that needs one")
        return self.book

    def _decide(self, s: Surroundings) -> tuple[str, str]:
        """The driving policy's action in ``s`` and its manoeuvre: a built-in on the paper's fluents
        (:func:`behavior.paper_decider`), else the rulebook's model of the lane."""
        if self._builtin_decide is not None:
            return self._builtin_decide(s)
        return self._book().decide(s)

    def _ideal(self, state: Mapping[str, bool]) -> str:
        """The driving policy's action in the placed state."""
        if self.builtin is not None:
            return self.builtin.action(state)
        return self._book().model(self.spec.lane).action(state)

    def _model_state(self, s: Surroundings) -> dict[str, bool]:
        """The fluents of the model deciding in the lane of ``s``, from its tracks."""
        return self._book().state(s.tracks, s.lane, s.offset_in_lane_m, s.lane_width_m)

    def _state(self) -> dict[str, bool]:
        """The deciding model's state the scenario places, every fluent in the rules file's order (a
        built-in's: the paper's).

        ``--config`` is the paper vocabulary's shortcut: it names the regions N, NW, SW, W."""
        spec = self.spec
        model = None if self.book is None else self.book.model(spec.lane)
        vocabulary = PAPER if model is None else model.vocabulary
        if spec.kind == "paper":
            given = Occupancy.from_config(spec.config or "").fluents()
            names = {f.name for f in vocabulary.region_fluents}
            if set(given) != names:
                raise UserError(
                    f"--config names the paper's regions, but {model.rules if model else 'the model'} has other "
                    "fluents",
                    where=flag_or_name("config"),
                    hint="give its state with --state fluent=T/F,...",
                )
        else:
            given = dict(spec.state or ())
        return states.complete(
            vocabulary, given, lane=spec.lane, n_lanes=spec.lanes,
            order=list(given) if model is None else model.policy.fluents, where=flag_or_name("state"),
        )  # fmt: skip

    def _video(self, world: World, observer: Observer, road: RoadGeometry) -> VideoRecorder | None:
        if self.spec.video_path is None:
            return None
        from ego_sim.sensors.camera import Camera
        from ego_sim.video import VideoRecorder

        camera = observer.camera
        if camera is None:  # ground truth: a clean camera just for the video
            if self.reuse is not None:
                self.reuse.close_sensors()  # the only GL context open while it films
            clean = dataclasses.replace(self.camera_spec, noise_std_frac=0.0)
            camera = self.video_camera = Camera(world, clean, seeding.stream(0, "video"))
        return VideoRecorder(self.spec.video_path, camera, road, fps=self.camera_spec.rate_hz, car=self.car)

    def _observer(self, world: World, road: RoadGeometry) -> Observer:
        if self.spec.perception == "ground_truth":
            return GroundTruthObserver(road, self.camera_spec, self.camera_spec.rate_hz, self.lidar_spec.rate_hz)
        if self.reuse is not None:
            return self.reuse.sensors(world, self.camera_spec, self.lidar_spec, self.spec.seed, self.car)
        from ego_sim.observe_sensors import SensorObserver

        return SensorObserver(world, self.camera_spec, self.lidar_spec, self.spec.seed, car=self.car)
