"""The traffic bridge: SUMO, embedded through libsumo, on the road from ``sumo_net/``.

One :class:`Traffic` is one SUMO run. It starts SUMO, inserts the scenario
cars and the what-if flows (planned by :mod:`~ego_sim.traffic.flows`), keeps
the ego car's SUMO twin where MuJoCo puts it (:mod:`~ego_sim.traffic.twin`),
steps SUMO, and hands every other vehicle back as
:class:`~ego_sim.types.VehicleState` records in the world frame; with an
output directory it also writes what replays the run
(:mod:`~ego_sim.traffic.replay`). Nothing from libsumo leaves the package.
SUMO's conventions (front bumper, angles) are in
:mod:`~ego_sim.traffic.conventions`.

Facts about SUMO this module relies on:

* libsumo runs one simulation per process. ``close()`` then a new
  ``Traffic`` works; two open at once do not, and this module refuses it.
* A vehicle does not move in the step it is inserted: after the step that
  inserts it, SUMO reports it at its depart position.
* A vehicle arrives (and leaves the simulation) when its front bumper passes
  the end of its route.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

import libsumo
import numpy as np

from ego_sim.errors import EpisodeError, UserError
from ego_sim.traffic import flows, ssm
from ego_sim.traffic.cars import Cars, car_type
from ego_sim.traffic.conventions import (
    CAR_TYPE,
    EGO_ID,
    HIDDEN_IDS,
    LC_MODE_TRACI_NO_COLLISION,
    SHADOW_ID,
    lane_id,
    processing_options,
)
from ego_sim.traffic.net import read_road, vtypes_path
from ego_sim.traffic.replay import FCD_PRECISION, SumoOutput
from ego_sim.traffic.twin import EgoTwin
from ego_sim.types import EgoPose, RoadGeometry, SsmSummary, SumoCollision, VehicleState

_PI = math.pi
_TWO_PI = 2.0 * math.pi  # as ego_sim.traffic.conventions' heading_from_sumo_angle uses it

log = logging.getLogger(__name__)

SUMO_WARNINGS_LOGGER = "ego_sim.traffic.sumo"
"""The logger whose level decides whether SUMO prints its own warnings (INFO or lower: it does)."""

_VARS = (libsumo.VAR_POSITION, libsumo.VAR_ANGLE, libsumo.VAR_SPEED, libsumo.VAR_LANE_INDEX)
_SIM_VARS = (
    libsumo.VAR_DEPARTED_VEHICLES_IDS,
    libsumo.VAR_ARRIVED_VEHICLES_IDS,
    libsumo.VAR_TELEPORT_STARTING_VEHICLES_IDS,
    libsumo.VAR_COLLIDING_VEHICLES_NUMBER,
)
_POS, _ANGLE, _SPEED, _LANE = _VARS
_DEPARTED, _ARRIVED, _TELEPORTED, _N_COLLIDING = _SIM_VARS

_TURNS_KEPT = 4096
"""SUMO angles whose heading :meth:`Traffic._state` remembers (cars changing lanes pass through many)."""

# The one Traffic open in this process (libsumo allows one simulation per process).
_open: list[Traffic] = []

_XERCES_INITIALIZE = "16XMLPlatformUtils10InitializeEPKcS2_PNS_12PanicHandlerEPNS_13MemoryManagerE"
"""``xercesc_3_N::XMLPlatformUtils::Initialize(const char*, const char*, PanicHandler*, MemoryManager*)``, mangled
without its namespace (``_ZN11xercesc_3_2`` before it for Xerces-C 3.2)."""
_xerces_held: list[bool] = []  # [whether the hold took], once SUMO has run in this process


def _hold_xerces() -> bool:
    """Keep SUMO's XML parser, Xerces-C, set up from this SUMO run to the end of the process.

    Each ``libsumo.start`` sets Xerces up (``XMLPlatformUtils::Initialize``) and each ``close``
    tears it down (``Terminate``): its static tables (Unicode character ranges, transcoders) were
    built and freed again in every episode, about 3 ms of the 7.6 ms a start and close of the
    road's SUMO took here. Xerces counts its ``Initialize`` calls and tears down at the last
    ``Terminate`` only, so one more ``Initialize``, made once while SUMO runs (then it only counts:
    SUMO's own call set Xerces up), keeps it set up. Returns whether that took: False where the
    library or its entry point is not found (a SUMO linked otherwise), which changes only the time.
    """
    import ctypes

    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            paths = {line.split(maxsplit=5)[-1].strip() for line in maps if "libxerces-c" in line}
        (path,) = paths
        lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD)
    except (OSError, ValueError, AttributeError):
        return False
    for minor in range(1, 10):
        namespace = f"xercesc_3_{minor}"
        initialize = getattr(lib, f"_ZN{len(namespace)}{namespace}{_XERCES_INITIALIZE}", None)
        if initialize is not None:
            initialize.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_void_p, ctypes.c_void_p]
            initialize.restype = None
            initialize(b"en_US", None, None, None)  # Xerces' defaults (XMLUni::fgXercescDefaultLocale)
            return True
    return False


def _sumo_command(net_path: Path, vtypes: Path, *, seed: int, step_length_s: float, lc_duration_s: float) -> list[str]:
    options = {
        "net-file": str(net_path),
        "additional-files": str(vtypes),
        "seed": str(seed),
        "step-length": repr(step_length_s),
        "begin": "0",
        **processing_options(lc_duration_s),
        "precision": str(FCD_PRECISION),
        "no-step-log": "true",
        # SUMO prints its warnings (a teleport, an emergency brake) on stderr itself, not through logging:
        # they are shown when SUMO_WARNINGS_LOGGER is enabled for INFO (ego-sim -v).
        "no-warnings": "false" if logging.getLogger(SUMO_WARNINGS_LOGGER).isEnabledFor(logging.INFO) else "true",
        "duration-log.disable": "true",
        # SUMO validates XML against schemas only when it finds SUMO_HOME; never needed here.
        "xml-validation": "never",
    }
    return ["sumo", *(arg for name, value in options.items() for arg in (f"--{name}", value))]


class Traffic:
    """One SUMO run on the road, with the ego car's twin in it.

    Args:
        net_path: the built network (``ego_sim.traffic.net.ensure_net()``).
        seed: SUMO's ``--seed``. SUMO's cars have no random dawdling (sigma 0),
            so the seed matters only where SUMO itself draws.
        step_length_s: SUMO step, also the co-simulation step [s].
        output_dir: when given, SUMO writes its FCD output (``fcd.xml``) and
            collision output (``collisions.xml``) there, with a
            ``replay.sumocfg`` that replays the run (:mod:`~ego_sim.traffic.replay`),
            and SUMO's SSM output (``ssm.xml``, :mod:`~ego_sim.traffic.ssm`);
            without it the SSM output goes to a temporary file, read and
            removed at :meth:`close`.
        lane_change_duration_s: how long a SUMO car's lane change takes [s].
            0 (SUMO's default): it changes lanes within one step. > 0: SUMO's
            continuous lane changing, smooth sideways motion, at about 5x the
            step cost in dense traffic (see :mod:`~ego_sim.traffic.twin`).
        view_range_m: None: :meth:`step` returns every vehicle. A distance [m]:
            it returns only the vehicles whose front bumper is within that
            distance of the ego twin's front bumper (SUMO selects them, through
            a context subscription around the twin), which keeps the cost per
            step flat in dense traffic; before :meth:`add_ego` it returns none.
            Lost vehicles are then detected only among those in range.

    Raises:
        UserError: bad arguments, or SUMO refuses to start (with SUMO's message).
        EpisodeError: another Traffic is still open in this process.
    """

    def __init__(
        self,
        net_path: Path,
        *,
        seed: int,
        step_length_s: float = 0.05,
        output_dir: Path | None = None,
        lane_change_duration_s: float = 0.0,
        view_range_m: float | None = None,
    ) -> None:
        if not step_length_s > 0:
            raise UserError(f"SUMO step length must be positive, got {step_length_s} s", where="step_length_s")
        if not lane_change_duration_s >= 0:
            raise UserError(
                f"lane change duration must be >= 0 s, got {lane_change_duration_s} s", where="lane_change_duration_s"
            )
        if view_range_m is not None and not view_range_m > 0:
            raise UserError(f"view range must be positive, got {view_range_m} m", where="view_range_m")
        if _open:
            raise EpisodeError("libsumo runs one simulation per process and another Traffic is still open")
        net_path = Path(net_path)
        self._road: RoadGeometry = read_road(net_path)
        self._dt = float(step_length_s)
        vtypes = vtypes_path(net_path.parent)
        if not vtypes.exists():
            raise UserError("vehicle type file not found next to the net", where=vtypes)
        cmd = _sumo_command(
            net_path, vtypes, seed=int(seed), step_length_s=self._dt, lc_duration_s=float(lane_change_duration_s)
        )
        self._output: SumoOutput | None = None
        if output_dir is not None:
            self._output = SumoOutput(
                Path(output_dir), net_path=net_path, vtypes_path=vtypes, seed=int(seed), step_length_s=self._dt,
                lane_change_duration_s=float(lane_change_duration_s),
            )  # fmt: skip
            cmd += self._output.sumo_options()
        self._ssm: SsmSummary | None = None
        self._time_s = 0.0
        self._view_range_m = None if view_range_m is None else float(view_range_m)
        self._size_m: dict[str, tuple[float, float]] = {}  # vehicle id -> (length, width) [m]
        self._turns: dict[float, tuple[float, float, float]] = {}  # SUMO angle [deg] -> heading [rad], cos, sin
        self._prev_results: dict[str, dict[int, Any]] = {}
        self._collisions: list[SumoCollision] = []
        self._lost: list[tuple[str, str]] = []
        self._twin = EgoTwin(self._road)
        self._inflow: flows.Inflow | None = None

        self._closed = True  # until SUMO runs
        if libsumo.simulation.isLoaded():
            raise EpisodeError("libsumo already runs a simulation in this process (not one of ours)")
        # SUMO's SSM output goes beside the others, or to a temporary file of our own, removed at close()
        # (a file, not a directory: on ext4 removing the directory took about 2 ms, removing the file 0.02 ms).
        self._ssm_tmp = self._output is None
        if self._output is None:
            fd, name = tempfile.mkstemp(prefix="ego_sim_ssm_", suffix=".xml")
            os.close(fd)
            self._ssm_path = Path(name)
        else:
            self._ssm_path = self._output.dir / ssm.SSM_FILE
        cmd += ssm.sumo_options(self._ssm_path)
        log.debug("starting %s", " ".join(cmd))
        try:
            libsumo.start(cmd)
        except libsumo.TraCIException as exc:
            if self._ssm_tmp:
                self._ssm_path.unlink(missing_ok=True)
            raise UserError(f"SUMO did not start: {exc}", where=net_path) from exc
        _open.append(self)
        self._closed = False
        if not _xerces_held:
            _xerces_held.append(_hold_xerces())
        try:
            self._cars = Cars(self._road, self._dt, libsumo.lane.getMaxSpeed(lane_id(self._road.edge_id, 0)))
            libsumo.simulation.subscribe(_SIM_VARS)
            if self._output is not None:
                self._output.start()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ properties

    @property
    def road(self) -> RoadGeometry:
        """The road's geometry, read from the net."""
        return self._road

    @property
    def time_s(self) -> float:
        """SUMO's simulation time [s]."""
        return self._time_s

    @property
    def step_length_s(self) -> float:
        return self._dt

    # ------------------------------------------------------------------ cars

    def add_car(
        self,
        vid: str,
        *,
        lane: int,
        x_m: float,
        speed_mps: float,
        keep_lane: bool = True,
        vtype: str = CAR_TYPE,
    ) -> None:
        """Insert a SUMO car now, its centre at ``x_m`` [m] on ``lane``, driving at ``speed_mps`` [m/s].

        ``speed_mps`` is also its desired speed: it cruises at it unless its
        car-following makes it brake. With ``keep_lane`` SUMO never changes its
        lane (it follows a slower car instead of overtaking). The insertion is
        forced (SUMO's insertion checks do not delay it): in the output of the
        next :meth:`step` the car is there, its centre at ``x_m``.
        """
        self._check_open()
        self._cars.add(vid, lane=lane, x_m=x_m, speed_mps=speed_mps, keep_lane=keep_lane, vtype=vtype)

    def command_speed(self, vid: str, speed_mps: float | None, *, checked: bool = True) -> None:
        """Command a SUMO car's speed [m/s] from the next step on; None gives it back to its driver.

        With ``checked=False`` SUMO's safe-speed and acceleration limits are off
        for that car: it drives at ``speed_mps`` into whatever is ahead (how
        tests force a collision).
        """
        self._check_open()
        self._cars.command_speed(vid, speed_mps, checked=checked)

    def set_desired_speed(self, vid: str, speed_mps: float) -> None:
        """Give a SUMO car a new desired speed [m/s]; its own driver (Krauss) gets there at its acceleration and
        keeps its safe gap meanwhile (a commanded speed would be capped at the old desired speed)."""
        self._check_open()
        try:
            self._cars.set_desired_speed(vid, speed_mps)
        except libsumo.TraCIException as exc:
            raise UserError(f"cannot set the speed of vehicle {vid!r}: {exc}", where="set_desired_speed") from exc

    def change_lane(self, vid: str, lane: int, *, hold_s: float = 1e6, avoid_collision: bool = False) -> None:
        """Make a SUMO car change to ``lane`` from the next step on and stay there ``hold_s`` [s] (by default
        for good). It moves across in ``lane_change_duration_s`` (within one step when that is 0), so a
        scenario's cut-in is seen crossing, not jumping. ``avoid_collision``: it waits rather than change
        into a car beside it (SUMO's lane-change mode 256), though not for others' safe gaps.

        Raises:
            UserError: no such lane, or SUMO refuses (an unknown id).
        """
        self._check_open()
        if not 0 <= lane < self._road.n_lanes:
            raise UserError(f"lane {lane} does not exist (the road has {self._road.n_lanes})", where="change_lane")
        self._cars.change_lane(vid, lane, hold_s=hold_s, mode=LC_MODE_TRACI_NO_COLLISION if avoid_collision else None)

    def add_flows(
        self,
        density_veh_per_km_per_lane: float,
        speed_range_mps: tuple[float, float],
        rng: np.random.Generator,
        *,
        ego_clearance_m: float = 20.0,
        ego_start: flows.EgoStart | None = None,
    ) -> float | None:
        """What-if traffic on every lane at ``density_veh_per_km_per_lane`` [veh/km/lane].

        The road is filled now (:func:`~ego_sim.traffic.flows.plan_fill`:
        cars about one mean spacing apart, none within ``ego_clearance_m`` [m]
        of the ego twin when :meth:`add_ego` came first, none faster than it
        can follow), then each lane gets an inflow at its start
        (:class:`~ego_sim.traffic.flows.Inflow`). Every car's desired speed is
        uniform in ``speed_range_mps`` [m/s]; SUMO's own car-following and
        lane changing drive them (:meth:`~ego_sim.traffic.cars.Cars.enter`:
        SUMO waits with an inflow car while the entry is blocked).

        Randomness: positions and speeds are drawn from a generator spawned
        from ``rng`` here, so later draws from ``rng`` by the caller do not
        change the traffic. SUMO itself draws nothing (sigma 0, speedDev 0).

        Returns the ego twin's start speed [m/s] (None without :meth:`add_ego`): its pose's speed,
        or less when the car ahead of it is too close (``ego_start``: the ego's blind time and
        speed-up, :func:`~ego_sim.traffic.flows.safe_ego_speed_mps`); the twin is set to it, and
        the caller starts its ego at it.
        """
        self._check_open()
        car = car_type(CAR_TYPE)
        flows.check_flow(density_veh_per_km_per_lane, speed_range_mps, car)
        if self._inflow is not None:
            raise UserError("flows were already added to this run", where="add_flows")
        rng = rng.spawn(1)[0]
        ego = self._twin.pose
        plan, ego_speed = flows.plan_fill(
            self._road, density_veh_per_km_per_lane, speed_range_mps, rng, car, ego=ego,
            ego_clearance_m=ego_clearance_m, ego_start=ego_start,
        )  # fmt: skip
        if ego is not None and ego_speed is not None and ego_speed != ego.speed_mps:
            self._twin.move(dataclasses.replace(ego, speed_mps=ego_speed))
        for c in plan:
            self._cars.insert(
                c.id, lane=c.lane, x_m=c.x_m, speed_mps=c.speed_mps, desired_mps=c.desired_mps, vtype=CAR_TYPE,
                where="add_flows",
            )  # fmt: skip
        self._inflow = flows.Inflow(
            self._road.n_lanes, density_veh_per_km_per_lane, speed_range_mps, rng, start_s=self._time_s
        )
        return ego_speed

    def _feed_inflow(self) -> None:
        if self._inflow is None:
            return
        for c in self._inflow.due(self._time_s):
            self._cars.enter(c)

    # ------------------------------------------------------------------ the ego twin

    def add_ego(self, pose: EgoPose) -> None:
        """Insert the ego car's SUMO twin (id ``"ego"``, type ``"ego"``) at ``pose``, with the pose's footprint.

        The twin is driven only by :meth:`move_ego`: SUMO never changes its
        lane or speed. SUMO's drivers see it as a car: they brake for it, keep
        their gap to it and do not change lanes into it.
        """
        self._check_open()
        self._twin.add(pose)
        if self._view_range_m is not None:
            try:
                libsumo.vehicle.subscribeContext(EGO_ID, libsumo.CMD_GET_VEHICLE_VARIABLE, self._view_range_m, _VARS)
            except libsumo.TraCIException as exc:
                raise UserError(f"SUMO refused the ego twin: {exc}", where="add_ego") from exc
        self._twin.move(pose)

    def move_ego(self, pose: EgoPose) -> None:
        """Put the ego twin at ``pose`` (centre, heading, speed) for the next step (:meth:`EgoTwin.move`).

        Raises:
            EpisodeError: the twin is no longer in SUMO, or SUMO cannot place it.
        """
        self._check_open()
        self._twin.move(pose)

    def release_ego(self, cruise_mps: float) -> None:
        """SUMO's own car-following and lane-change models drive the twin from now on (:meth:`EgoTwin.release`)."""
        self._check_open()
        self._twin.release(cruise_mps)

    def ego_twin_state(self) -> VehicleState | None:
        """The ego twin as SUMO has it after the last step (None before it is inserted or after it left)."""
        r = self._prev_results.get(EGO_ID)
        return None if r is None else self._state(EGO_ID, r)

    # ------------------------------------------------------------------ stepping

    def step(self) -> tuple[VehicleState, ...]:
        """Advance SUMO one step; every vehicle but the ego twin, in the world frame.

        Raises:
            EpisodeError: SUMO fails during the step.
        """
        self._check_open()
        try:
            self._feed_inflow()
            libsumo.simulationStep()
            self._time_s = libsumo.simulation.getTime()
            results = self._collect(libsumo.simulation.getSubscriptionResults())
        except libsumo.TraCIException as exc:
            raise EpisodeError(f"SUMO step failed at t={self._time_s:.2f} s: {exc}") from exc
        state = self._state
        return tuple([state(vid, r) for vid, r in results.items() if vid not in HIDDEN_IDS])

    def _collect(self, sim: dict[int, Any]) -> dict[str, dict[int, Any]]:
        """Book-keeping after a step (new subscriptions, lost vehicles, collisions); the vehicles' raw results."""
        vehicle = libsumo.vehicle
        departed = sim[_DEPARTED]
        if forced := self._cars.take_forced():
            departed = (*departed, *forced)
        subscribe_each = self._view_range_m is None
        for vid in departed:
            if vid == SHADOW_ID:
                continue
            if subscribe_each:
                vehicle.subscribe(vid, _VARS)
            self._size_m[vid] = (vehicle.getLength(vid), vehicle.getWidth(vid))
        if self._inflow is not None:
            self._inflow.departed(departed)

        lost: list[tuple[str, str]] = [(vid, "teleported by SUMO") for vid in sim[_TELEPORTED]]
        for vid in sim[_ARRIVED]:
            if vid == SHADOW_ID:  # it reached the end of the road
                self._twin.shadow_arrived()
                continue
            last = self._prev_results.get(vid)
            self._size_m.pop(vid, None)
            if last is None:
                continue
            front_m = last[_POS][0] - self._road.x_start_m
            # A vehicle arrives when its front passes the end of the road; within one step's
            # travel (plus a margin) of the end is a normal arrival.
            if front_m + last[_SPEED] * self._dt * 2 + 0.5 < self._road.length_m:
                lost.append((vid, f"removed by SUMO at x={last[_POS][0]:.1f} m before the end of the road"))
        self._lost = lost
        self._collisions = self._read_collisions() if sim[_N_COLLIDING] else []

        results: dict[str, dict[int, Any]]
        if subscribe_each:
            results = vehicle.getAllSubscriptionResults()
        elif self._twin.added:
            results = vehicle.getContextSubscriptionResults(EGO_ID)
            if EGO_ID not in results:  # the twin left SUMO (its context went with it)
                results = {}
        else:
            results = {}
        self._prev_results = results
        return results

    def _state(self, vid: str, r: dict[int, Any]) -> VehicleState:
        length_m, width_m = self._size_m[vid]
        front_x_m, front_y_m = r[_POS]
        angle = r[_ANGLE]
        turn = self._turns.get(angle)
        if turn is None:  # SUMO's cars mostly drive at 90 degrees: each angle's heading is worked out once
            if len(self._turns) >= _TURNS_KEPT:
                self._turns.clear()
            # heading_from_sumo_angle and centre_from_front written out: this runs for every car at every step
            h = _PI - (_PI - math.radians(90.0 - angle)) % _TWO_PI
            turn = self._turns[angle] = (h, math.cos(h), math.sin(h))
        h, cos_h, sin_h = turn
        half = length_m / 2
        lane = r[_LANE]
        return VehicleState(
            vid, front_x_m - half * cos_h, front_y_m - half * sin_h, h, r[_SPEED], length_m, width_m,
            lane if 0 <= lane < len(self._road.lane_center_y_m) else -1,  # off any lane: SUMO's INVALID_INT
        )  # fmt: skip

    def _read_collisions(self) -> list[SumoCollision]:
        return [
            SumoCollision(time_s=self._time_s, collider=c.collider, victim=c.victim, kind=c.type)
            for c in libsumo.simulation.getCollisions()
            if SHADOW_ID not in (c.collider, c.victim)
        ]

    def collisions(self) -> list[SumoCollision]:
        """Collisions SUMO detected during the last step (between any two vehicles, the ego twin included)."""
        return list(self._collisions)

    def lost_vehicles(self) -> list[tuple[str, str]]:
        """(id, reason) of vehicles SUMO teleported or removed during the last step without arriving.

        A car whose front passed the end of the road arrived normally and is not lost.
        """
        return list(self._lost)

    # ------------------------------------------------------------------ life cycle

    def _check_open(self) -> None:
        if self._closed:
            raise EpisodeError("this Traffic is closed")

    def ssm(self) -> SsmSummary:
        """SUMO's surrogate safety measures of the ego over the run, read from its SSM output at :meth:`close`.

        Raises:
            EpisodeError: the run is not closed yet (SUMO writes the output at its end), or the output is unreadable.
        """
        if self._ssm is None:
            if not getattr(self, "_closed", True):
                raise EpisodeError("SUMO's SSM output is complete only after close()")
            raise EpisodeError("SUMO wrote no SSM output")
        return self._ssm

    def close(self) -> None:
        """End the SUMO run (output files are complete after this) and read its SSM output. Safe to call twice."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        try:
            if self._output is not None:
                self._output.finish(end_s=self._time_s)
        finally:
            try:
                libsumo.close()
            finally:
                if self in _open:
                    _open.remove(self)
                self._read_ssm()

    def _read_ssm(self) -> None:
        path = self._ssm_path
        try:
            # SUMO writes the file when the first equipped vehicle is built (our temporary one is there, empty, before).
            if path.exists() and path.stat().st_size > 0:
                self._ssm = ssm.summarize(ssm.read_conflicts(path))
            elif self._twin.added:
                self._ssm = None
            else:
                self._ssm = SsmSummary()
        finally:
            if self._ssm_tmp:
                path.unlink(missing_ok=True)

    def __enter__(self) -> Traffic:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
