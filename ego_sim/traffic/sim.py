"""The traffic bridge: SUMO, embedded through libsumo, on the road from ``sumo_net/``.

One :class:`Traffic` is one SUMO run. It inserts the scenario cars and the
what-if flows, keeps the ego car's SUMO twin where MuJoCo puts it, steps SUMO,
and hands every other vehicle back as :class:`~ego_sim.types.VehicleState`
records in the world frame. Nothing from libsumo leaves this module.

Facts about SUMO the conversions rely on:

* SUMO reports a vehicle's position as the centre of its *front bumper*; our
  records hold the centre of the bounding box.
* SUMO's angle is in degrees, 0 = north (+y), clockwise; ours is radians,
  0 = +x, counter-clockwise. heading_rad = radians(90 - angle).
* libsumo runs one simulation per process. ``close()`` then a new
  ``Traffic`` works; two open at once do not, and this module refuses it.
* A vehicle does not move in the step it is inserted: after the step that
  inserts it, SUMO reports it at its depart position.
* ``vehicle.moveToXY(..., keepRoute=2)`` puts a vehicle at any x, y (mapped to
  the nearest lane, with a lateral offset) during the next step; followers
  compute their speed from the speed set with ``setSpeed``.
* With SUMO's standard (non-sublane) model a vehicle is on exactly one lane:
  a car in the next lane does not see an ego twin that overlaps its lane only
  partly. SUMO's own remedies cost too much per step in dense traffic: the
  sublane model about 10x, and continuous lane changing
  (``--lanechange.duration`` > 0, which gives a vehicle a "shadow" on the lane
  it overlaps) about 5x, because SUMO then checks collisions between all pairs
  of vehicles on a lane. So this bridge keeps its own shadow: while the twin
  overlaps a neighbouring lane, a second vehicle ``ego.shadow`` of the twin's
  size is kept on that lane beside it, at the same front-bumper x and speed;
  drivers there brake for it and do not change lanes into it. It is never
  returned by :meth:`Traffic.step`, and SUMO collisions with it are dropped
  (it is a stand-in, not a body: the MuJoCo contacts judge real crashes).
* ``vehicle.getLeader`` measures from the follower's front bumper *plus its
  minGap* to the leader's rear bumper.

Replaying a run that wrote an output directory: ``sumo-gui -c replay.sumocfg``
in that directory (SUMO's ``fcd-replay`` device drives every recorded vehicle,
the ego twin included, along its recorded trajectory).
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import libsumo
import numpy as np

from ego_sim.errors import EpisodeError, UserError
from ego_sim.traffic.net import VTYPE_FILE, read_road, vtypes_path
from ego_sim.types import EgoPose, RoadGeometry, SumoCollision, VehicleState

EGO_ID = "ego"
SHADOW_ID = "ego.shadow"
_HIDDEN = frozenset((EGO_ID, SHADOW_ID))  # ids step() never returns
EGO_TYPE = "ego"
CAR_TYPE = "car"
ROUTE_ID = "road"  # defined in vtypes.add.xml: the one edge of the road

FCD_FILE = "fcd.xml"
COLLISION_FILE = "collisions.xml"
REPLAY_FILE = "replay.sumocfg"
DERIVED_TYPES_FILE = "derived_types.add.xml"

# SUMO lane-change mode bits (TraCI "change lane mode"): 0 = no lane change of SUMO's own
# (strategic, cooperative, speed gain, keep-right all off); 1621 is SUMO's default.
LC_MODE_KEEP_LANE = 0
LC_MODE_DEFAULT = 1621
# SUMO speed mode bits: 0 = the commanded speed is taken as is, no safe-speed, acceleration or
# deceleration limit; 31 is SUMO's default (all checks on).
SPEED_MODE_UNCHECKED = 0
SPEED_MODE_DEFAULT = 31

_VARS = (libsumo.VAR_POSITION, libsumo.VAR_ANGLE, libsumo.VAR_SPEED, libsumo.VAR_LANE_INDEX)
_SIM_VARS = (
    libsumo.VAR_DEPARTED_VEHICLES_IDS,
    libsumo.VAR_ARRIVED_VEHICLES_IDS,
    libsumo.VAR_TELEPORT_STARTING_VEHICLES_IDS,
    libsumo.VAR_COLLIDING_VEHICLES_NUMBER,
)
_POS, _ANGLE, _SPEED, _LANE = _VARS
_DEPARTED, _ARRIVED, _TELEPORTED, _N_COLLIDING = _SIM_VARS

_TWO_PI = 2.0 * math.pi

# The one Traffic open in this process (libsumo allows one simulation per process).
_open: list[Traffic] = []


def heading_from_sumo_angle(angle_deg: float) -> float:
    """SUMO angle (degrees, 0 = north, clockwise) -> heading (rad, 0 = +x, CCW) in (-pi, pi]."""
    h = math.radians(90.0 - angle_deg)
    return math.pi - (math.pi - h) % _TWO_PI


def sumo_angle_from_heading(heading_rad: float) -> float:
    """Heading (rad, 0 = +x, CCW) -> SUMO angle (degrees, 0 = north, clockwise) in [0, 360)."""
    return (90.0 - math.degrees(heading_rad)) % 360.0


@dataclass(frozen=True, slots=True)
class _FlowConfig:
    density_veh_per_km_per_lane: float
    speed_range_mps: tuple[float, float]
    headway_mean_s: float


class Traffic:
    """One SUMO run on the road, with the ego car's twin in it.

    Args:
        net_path: the built network (``ego_sim.traffic.net.ensure_net()``).
        seed: SUMO's ``--seed``. SUMO's cars have no random dawdling (sigma 0),
            so the seed matters only where SUMO itself draws.
        step_length_s: SUMO step, also the co-simulation step [s].
        output_dir: when given, SUMO writes its FCD output (``fcd.xml``) and
            collision output (``collisions.xml``) there, and this class writes
            ``replay.sumocfg`` with copies of the net and vehicle types, so
            ``sumo-gui -c replay.sumocfg`` in that folder replays the run.
        lane_change_duration_s: how long a SUMO car's lane change takes [s].
            0 (SUMO's default): it changes lanes within one step. > 0: SUMO's
            continuous lane changing, smooth sideways motion, at about 5x the
            step cost in dense traffic (see the module docstring).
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
        self._net_path = Path(net_path)
        self._road: RoadGeometry = read_road(self._net_path)
        self._n_lanes = self._road.n_lanes
        self._dt = float(step_length_s)
        self._seed = int(seed)
        vtypes = vtypes_path(self._net_path.parent)
        if not vtypes.exists():
            raise UserError("vehicle type file not found next to the net", where=vtypes)
        self._output_dir = None if output_dir is None else Path(output_dir)

        cmd = [
            "sumo",
            "--net-file",
            str(self._net_path),
            "--additional-files",
            str(vtypes),
            "--seed",
            str(self._seed),
            "--step-length",
            repr(self._dt),
            "--begin",
            "0",
            # A collision is actual contact of the bounding boxes, not an intrusion into minGap.
            "--collision.mingap-factor",
            "0",
            # warn: the collision is reported (and written to the collision output); both vehicles
            # stay where they are, none is teleported or removed.
            "--collision.action",
            "warn",
            "--collision.check-junctions",
            "true",
            # Non-positive disables teleporting a vehicle stuck in a jam.
            "--time-to-teleport",
            "-1",
            "--lanechange.duration",
            repr(float(lane_change_duration_s)),
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--duration-log.disable",
            "true",
            # SUMO validates XML against schemas only when it finds SUMO_HOME; never needed here.
            "--xml-validation",
            "never",
        ]
        if self._output_dir is not None:
            self._output_dir.mkdir(parents=True, exist_ok=True)
            cmd += [
                "--fcd-output",
                str(self._output_dir / FCD_FILE),
                "--collision-output",
                str(self._output_dir / COLLISION_FILE),
            ]
        self._time_s = 0.0
        self._view_range_m = None if view_range_m is None else float(view_range_m)
        self._size_m: dict[str, tuple[float, float]] = {}  # vehicle id -> (length, width) [m]
        self._prev_results: dict[str, dict[int, Any]] = {}
        self._added: set[str] = set()
        self._forced: list[str] = []  # ids inserted with moveTo, to subscribe after the next step
        self._ego_added = False
        self._ego_length_m = 0.0
        self._ego_width_m = 0.0
        self._ego_size_custom = False
        self._lane_speed_mps = 0.0  # the lanes' speed limit [m/s], read once SUMO runs
        self._shadow_lane: int | None = None  # lane of the twin's shadow, None when it has none
        self._ego_pose: EgoPose | None = None  # the last pose the twin was moved to
        self._collisions: list[SumoCollision] = []
        self._lost: list[tuple[str, str]] = []
        self._flow: _FlowConfig | None = None
        self._flow_rng: np.random.Generator | None = None
        self._next_inflow_s: list[float] = []
        self._inflow_count = 0
        self._inflow_pending: dict[int, str] = {}  # lane -> id of the inflow car not inserted yet

        self._closed = True  # until SUMO runs
        if libsumo.simulation.isLoaded():
            raise EpisodeError("libsumo already runs a simulation in this process (not one of ours)")
        try:
            libsumo.start(cmd)
        except libsumo.TraCIException as exc:
            raise UserError(f"SUMO did not start: {exc}", where=self._net_path) from exc
        _open.append(self)
        self._closed = False
        self._lane_change_duration_s = float(lane_change_duration_s)
        try:
            self._lane_speed_mps = libsumo.lane.getMaxSpeed(f"{self._road.edge_id}_0")
            libsumo.simulation.subscribe(_SIM_VARS)
            if self._output_dir is not None:
                self._copy_inputs(self._output_dir, vtypes)
                self._write_replay_config(self._output_dir, end_s=None)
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
        where = f"add_car({vid!r})"
        if vid in _HIDDEN or vid in self._added:
            raise UserError(f"vehicle id {vid!r} is already used", where=where)
        if not 0 <= lane < self._road.n_lanes:
            raise UserError(f"lane {lane} does not exist (the road has {self._road.n_lanes})", where=where)
        if not speed_mps >= 0:
            raise UserError(f"speed must be >= 0 m/s, got {speed_mps}", where=where)
        self._insert(vid, lane=lane, x_m=x_m, speed_mps=speed_mps, desired_mps=speed_mps, vtype=vtype, where=where)
        if keep_lane:
            libsumo.vehicle.setLaneChangeMode(vid, LC_MODE_KEEP_LANE)

    def _insert(
        self, vid: str, *, lane: int, x_m: float, speed_mps: float, desired_mps: float, vtype: str, where: str
    ) -> None:
        try:
            length_m = libsumo.vehicletype.getLength(vtype)
        except libsumo.TraCIException as exc:
            raise UserError(f"unknown vehicle type {vtype!r}", where=where, hint="see sumo_net/vtypes.add.xml") from exc
        front_m = x_m + length_m / 2 - self._road.x_start_m  # lane position of the front bumper
        if not length_m <= front_m <= self._road.length_m:
            raise UserError(f"x = {x_m} m puts the car off the road", where=where)
        lane_id = f"{self._road.edge_id}_{lane}"
        try:
            libsumo.vehicle.add(
                vid,
                ROUTE_ID,
                typeID=vtype,
                depart="now",
                departLane=str(lane),
                departPos=repr(front_m),
                departSpeed=repr(float(speed_mps)),
            )
            self._set_desired_speed(vid, desired_mps)
            # moveTo inserts a pending vehicle at once, without SUMO's insertion checks; the car then
            # drives one step, so it is put one step's travel behind its target.
            libsumo.vehicle.moveTo(vid, lane_id, max(front_m - speed_mps * self._dt, 0.0))
        except libsumo.TraCIException as exc:
            raise UserError(f"SUMO refused the car: {exc}", where=where) from exc
        self._added.add(vid)
        # A vehicle inserted with moveTo does not appear in SUMO's list of departed vehicles.
        self._forced.append(vid)

    def _set_desired_speed(self, vid: str, speed_mps: float) -> None:
        # A driver's desired speed is its speedFactor times the lane's limit. (setMaxSpeed would do
        # too, but SUMO gives the vehicle a private copy of its type, "car@<id>", which the FCD
        # output then names and a replay cannot find.)
        libsumo.vehicle.setSpeedFactor(vid, max(float(speed_mps), 1e-3) / self._lane_speed_mps)

    def command_speed(self, vid: str, speed_mps: float | None, *, checked: bool = True) -> None:
        """Command a SUMO car's speed [m/s] from the next step on; None gives it back to its driver.

        With ``checked=False`` SUMO's safe-speed and acceleration limits are off
        for that car: it drives at ``speed_mps`` into whatever is ahead (how
        tests force a collision).
        """
        self._check_open()
        try:
            if speed_mps is None:
                libsumo.vehicle.setSpeedMode(vid, SPEED_MODE_DEFAULT)
                libsumo.vehicle.setSpeed(vid, -1.0)  # a negative speed hands control back to the driver
            else:
                libsumo.vehicle.setSpeedMode(vid, SPEED_MODE_DEFAULT if checked else SPEED_MODE_UNCHECKED)
                libsumo.vehicle.setSpeed(vid, max(float(speed_mps), 0.0))
        except libsumo.TraCIException as exc:
            raise UserError(f"cannot command vehicle {vid!r}: {exc}", where="command_speed") from exc

    # ------------------------------------------------------------------ flows

    def add_flows(
        self,
        density_veh_per_km_per_lane: float,
        speed_range_mps: tuple[float, float],
        rng: np.random.Generator,
        *,
        ego_clearance_m: float = 20.0,
    ) -> None:
        """What-if traffic on every lane at ``density_veh_per_km_per_lane`` [veh/km/lane].

        The road is filled now: on each lane, cars one mean spacing
        (1000 / density m) apart, each shifted by a random fraction of the
        spacing, lanes staggered; no car whose centre is within
        ``ego_clearance_m`` [m] (along x) of the ego twin, when :meth:`add_ego`
        came first. No car starts faster than Krauss' safe speed behind the car
        (or the twin) ahead of it. Then each lane gets an inflow at its start at the rate that
        keeps the density at the mean desired speed (density x speed), with
        headways uniform in [0.5, 1.5] x the mean; an arrival is dropped while
        the lane's previous inflow car still waits for room. Every car's desired
        speed is uniform in ``speed_range_mps`` [m/s]; SUMO's own car-following
        and lane changing drive them.

        Randomness: positions and speeds are drawn from a generator spawned
        from ``rng`` here, so later draws from ``rng`` by the caller do not
        change the traffic. SUMO itself draws nothing (sigma 0, speedDev 0).
        """
        self._check_open()
        where = "add_flows"
        lo, hi = (float(v) for v in speed_range_mps)
        if not 0 < lo <= hi:
            raise UserError(f"speed range must satisfy 0 < low <= high, got {speed_range_mps}", where=where)
        length_m = libsumo.vehicletype.getLength(CAR_TYPE)
        min_gap_m = libsumo.vehicletype.getMinGap(CAR_TYPE)
        decel = libsumo.vehicletype.getDecel(CAR_TYPE)
        tau_s = libsumo.vehicletype.getTau(CAR_TYPE)
        jam_density = 1000.0 / (length_m + min_gap_m)
        if not 0 < density_veh_per_km_per_lane < jam_density:
            raise UserError(
                f"density must be in (0, {jam_density:.0f}) veh/km/lane (jam density of {length_m} m cars "
                f"{min_gap_m} m apart), got {density_veh_per_km_per_lane}",
                where=where,
            )
        if self._flow is not None:
            raise UserError("flows were already added to this run", where=where)
        rng = rng.spawn(1)[0]
        spacing_m = 1000.0 / density_veh_per_km_per_lane
        jitter_m = max(0.0, min(0.25 * spacing_m, (spacing_m - length_m - min_gap_m - 0.5) / 2))
        road = self._road
        n_lanes = road.n_lanes
        base_m = float(rng.uniform(0.0, spacing_m))
        count = 0
        for lane in range(n_lanes):
            first_m = road.x_start_m + length_m + (base_m + lane * spacing_m / n_lanes) % spacing_m
            centres = np.arange(first_m, road.x_end_m - length_m, spacing_m)
            centres = np.clip(
                centres + rng.uniform(-jitter_m, jitter_m, size=centres.size),
                road.x_start_m + length_m,
                road.x_end_m - length_m,
            )
            speeds = rng.uniform(lo, hi, size=centres.size)
            lead_rear_m, lead_speed = math.inf, 0.0
            ego = self._ego_pose
            ego_ahead = ego is not None and road.lane_of(ego.y_m) == lane  # the twin leads the cars behind it
            for x_m, v_des in zip(centres[::-1], speeds[::-1], strict=True):
                if ego is not None and abs(x_m - ego.x_m) < ego_clearance_m:
                    continue
                if ego is not None and ego_ahead and x_m < ego.x_m:
                    lead_rear_m, lead_speed = ego.x_m - ego.length_m / 2, max(ego.speed_mps, 0.0)
                    ego_ahead = False
                # Krauss' safe speed behind the car ahead (gap net of minGap), so that no car is
                # inserted faster than it can follow.
                gap_m = lead_rear_m - (x_m + length_m / 2) - min_gap_m
                v_safe = -tau_s * decel + math.sqrt((tau_s * decel) ** 2 + lead_speed**2 + 2 * decel * max(gap_m, 0.0))
                v0 = float(min(v_des, 0.95 * v_safe))
                self._insert(
                    f"fill.{lane}.{count}",
                    lane=lane,
                    x_m=float(x_m),
                    speed_mps=v0,
                    desired_mps=float(v_des),
                    vtype=CAR_TYPE,
                    where=where,
                )
                count += 1
                lead_rear_m, lead_speed = float(x_m) - length_m / 2, v0
        mean_speed = (lo + hi) / 2
        headway_mean_s = 1000.0 / (density_veh_per_km_per_lane * mean_speed)
        self._flow = flow = _FlowConfig(density_veh_per_km_per_lane, (lo, hi), headway_mean_s)
        self._flow_rng = rng
        self._next_inflow_s = [self._time_s + self._headway_s(flow, rng) for _ in range(n_lanes)]

    @staticmethod
    def _headway_s(flow: _FlowConfig, rng: np.random.Generator) -> float:
        return flow.headway_mean_s * float(rng.uniform(0.5, 1.5))

    def _feed_inflow(self) -> None:
        flow, rng = self._flow, self._flow_rng
        if flow is None or rng is None:
            return
        for lane, due_s in enumerate(self._next_inflow_s):
            if due_s > self._time_s + 1e-9:
                continue
            speed = float(rng.uniform(*flow.speed_range_mps))
            self._next_inflow_s[lane] = due_s + self._headway_s(flow, rng)
            if lane in self._inflow_pending:
                continue  # the lane's entry is still blocked: this arrival is dropped
            vid = f"flow.{lane}.{self._inflow_count}"
            self._inflow_count += 1
            # departPos "base": rear bumper at the lane's start; departSpeed "max": as fast as is safe,
            # up to the desired speed; SUMO waits with the insertion while the entry is blocked.
            libsumo.vehicle.add(
                vid, ROUTE_ID, typeID=CAR_TYPE, depart="now", departLane=str(lane), departPos="base", departSpeed="max"
            )
            self._set_desired_speed(vid, speed)
            self._added.add(vid)
            self._inflow_pending[lane] = vid

    # ------------------------------------------------------------------ the ego twin

    def add_ego(self, pose: EgoPose) -> None:
        """Insert the ego car's SUMO twin (id ``"ego"``, type ``"ego"``) at ``pose``, with the pose's footprint.

        The twin is driven only by :meth:`move_ego`: SUMO never changes its
        lane or speed. SUMO's drivers see it as a car: they brake for it, keep
        their gap to it and do not change lanes into it.
        """
        self._check_open()
        if self._ego_added:
            raise UserError("the ego twin was already added", where="add_ego")
        length_m = float(pose.length_m)
        front_m = pose.x_m + length_m / 2 - self._road.x_start_m
        if not length_m <= front_m <= self._road.length_m:
            raise UserError(f"ego x = {pose.x_m} m is off the road", where="add_ego")
        try:
            libsumo.vehicle.add(
                EGO_ID,
                ROUTE_ID,
                typeID=EGO_TYPE,
                depart="now",
                departLane=str(max(self._road.lane_of(pose.y_m), 0)),
                departPos=repr(front_m),
                departSpeed=repr(max(float(pose.speed_mps), 0.0)),
            )
            # A size other than the type's gives the twin a private type "ego@ego" (see _write_derived_types).
            self._ego_size_custom = not (
                math.isclose(length_m, libsumo.vehicletype.getLength(EGO_TYPE))
                and math.isclose(pose.width_m, libsumo.vehicletype.getWidth(EGO_TYPE))
            )
            if self._ego_size_custom:
                libsumo.vehicle.setLength(EGO_ID, length_m)
                libsumo.vehicle.setWidth(EGO_ID, float(pose.width_m))
            libsumo.vehicle.setSpeedMode(EGO_ID, SPEED_MODE_UNCHECKED)
            libsumo.vehicle.setLaneChangeMode(EGO_ID, LC_MODE_KEEP_LANE)
            if self._view_range_m is not None:
                libsumo.vehicle.subscribeContext(EGO_ID, libsumo.CMD_GET_VEHICLE_VARIABLE, self._view_range_m, _VARS)
        except libsumo.TraCIException as exc:
            raise UserError(f"SUMO refused the ego twin: {exc}", where="add_ego") from exc
        self._ego_added = True
        self._ego_length_m = length_m
        self._ego_width_m = float(pose.width_m)
        self._added.add(EGO_ID)
        self.move_ego(pose)

    def move_ego(self, pose: EgoPose) -> None:
        """Put the ego twin at ``pose`` (centre, heading, speed) for the next step.

        The twin's front bumper goes to the pose's centre plus half the length
        along the heading; its speed is the pose's forward speed, floored at 0
        (SUMO reads a negative commanded speed as "give control back").

        Raises:
            EpisodeError: the twin is no longer in SUMO, or SUMO cannot place it.
        """
        self._check_open()
        if not self._ego_added:
            raise UserError("the ego twin is not in SUMO yet", where="move_ego", hint="call add_ego first")
        h = pose.heading_rad
        half = self._ego_length_m / 2
        fx = pose.x_m + half * math.cos(h)
        fy = pose.y_m + half * math.sin(h)
        speed = max(float(pose.speed_mps), 0.0)
        self._ego_pose = pose
        try:
            libsumo.vehicle.moveToXY(EGO_ID, "", 0, fx, fy, sumo_angle_from_heading(h), 2)
            libsumo.vehicle.setSpeed(EGO_ID, speed)
            self._place_shadow(pose, fx, speed)
        except libsumo.TraCIException as exc:
            raise EpisodeError(
                f"SUMO cannot place the ego twin at x={pose.x_m:.2f} m y={pose.y_m:.2f} m: {exc}"
            ) from exc

    def _overlapped_lane(self, pose: EgoPose) -> int | None:
        """The lane other than the twin's that the ego's footprint reaches deepest into, if any.

        SUMO puts the twin on the lane under its front bumper, so that is the twin's lane.
        """
        road = self._road
        h = pose.heading_rad
        c, s = math.cos(h), math.sin(h)
        twin_lane = road.lane_of(pose.y_m + self._ego_length_m / 2 * s)
        half_y_m = self._ego_length_m / 2 * abs(s) + self._ego_width_m / 2 * abs(c)  # half the footprint's y extent
        low, high = pose.y_m - half_y_m, pose.y_m + half_y_m
        best, best_depth = None, 0.0
        for lane in range(road.n_lanes):
            if lane == twin_lane:
                continue
            right_m, left_m = road.lane_borders_y_m(lane)
            depth = min(high, left_m) - max(low, right_m)
            if depth > best_depth:
                best, best_depth = lane, depth
        return best

    def _place_shadow(self, pose: EgoPose, front_x_m: float, speed_mps: float) -> None:
        road = self._road
        on_road = road.x_start_m + self._ego_length_m <= front_x_m <= road.x_end_m
        lane = self._overlapped_lane(pose) if on_road else None
        vehicle = libsumo.vehicle
        if lane is None:
            if self._shadow_lane is not None:
                vehicle.remove(SHADOW_ID)
                self._shadow_lane = None
            return
        if self._shadow_lane is None:
            vehicle.add(
                SHADOW_ID,
                ROUTE_ID,
                typeID=EGO_TYPE,
                depart="now",
                departLane=str(lane),
                departPos=repr(front_x_m - road.x_start_m),
                departSpeed=repr(speed_mps),
            )
            if self._ego_size_custom:
                vehicle.setLength(SHADOW_ID, self._ego_length_m)
                vehicle.setWidth(SHADOW_ID, self._ego_width_m)
            vehicle.setSpeedMode(SHADOW_ID, SPEED_MODE_UNCHECKED)
            vehicle.setLaneChangeMode(SHADOW_ID, LC_MODE_KEEP_LANE)
        self._shadow_lane = lane
        # keepRoute=1 with the edge and lane given: the shadow goes on that lane's centre line,
        # beside the twin, aligned with the road.
        vehicle.moveToXY(SHADOW_ID, road.edge_id, lane, front_x_m, road.lane_center_y_m[lane], 90.0, 1)
        vehicle.setSpeed(SHADOW_ID, speed_mps)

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
        return tuple(state(vid, r) for vid, r in results.items() if vid not in _HIDDEN)

    def _collect(self, sim: dict[int, Any]) -> dict[str, dict[int, Any]]:
        """Book-keeping after a step (new subscriptions, lost vehicles, collisions); the vehicles' raw results."""
        vehicle = libsumo.vehicle
        departed = sim[_DEPARTED]
        if self._forced:
            departed = (*departed, *self._forced)
            self._forced = []
        subscribe_each = self._view_range_m is None
        for vid in departed:
            if vid == SHADOW_ID:
                continue
            if subscribe_each:
                vehicle.subscribe(vid, _VARS)
            self._size_m[vid] = (vehicle.getLength(vid), vehicle.getWidth(vid))
        if self._inflow_pending and departed:
            gone = set(departed)
            self._inflow_pending = {k: v for k, v in self._inflow_pending.items() if v not in gone}

        lost: list[tuple[str, str]] = [(vid, "teleported by SUMO") for vid in sim[_TELEPORTED]]
        for vid in sim[_ARRIVED]:
            if vid == SHADOW_ID:
                if self._shadow_lane is not None:  # it reached the end of the road
                    self._shadow_lane = None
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
        elif self._ego_added:
            results = vehicle.getContextSubscriptionResults(EGO_ID)
            if EGO_ID not in results:  # the twin left SUMO (its context went with it)
                results = {}
        else:
            results = {}
        self._prev_results = results
        return results

    def _state(self, vid: str, r: dict[int, Any]) -> VehicleState:
        length_m, width_m = self._size_m[vid]
        x_f, y_f = r[_POS]
        h = heading_from_sumo_angle(r[_ANGLE])
        half = length_m / 2
        return VehicleState(
            id=vid,
            x_m=x_f - half * math.cos(h),
            y_m=y_f - half * math.sin(h),
            heading_rad=h,
            speed_mps=r[_SPEED],
            length_m=length_m,
            width_m=width_m,
            lane=lane if 0 <= (lane := r[_LANE]) < self._n_lanes else -1,  # off any lane: SUMO's INVALID_INT
        )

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

    def leader(self, vid: str, max_distance_m: float = 200.0) -> tuple[str, float] | None:
        """(id, bumper-to-bumper gap [m]) of the vehicle ahead of ``vid`` in its lane, or None within range."""
        self._check_open()
        try:
            found = libsumo.vehicle.getLeader(vid, max_distance_m)
            min_gap_m = libsumo.vehicle.getMinGap(vid)
        except libsumo.TraCIException as exc:
            raise UserError(f"unknown vehicle {vid!r}: {exc}", where="leader") from exc
        if not found or not found[0]:
            return None
        return found[0], float(found[1]) + min_gap_m  # SUMO measures from front + minGap

    def leader_gap_m(self, vid: str, max_distance_m: float = 200.0) -> float | None:
        """Bumper-to-bumper gap [m] from ``vid`` to the vehicle ahead in its lane, or None within range."""
        found = self.leader(vid, max_distance_m)
        return None if found is None else found[1]

    # ------------------------------------------------------------------ life cycle

    def _check_open(self) -> None:
        if self._closed:
            raise EpisodeError("this Traffic is closed")

    def close(self) -> None:
        """End the SUMO run (output files are complete after this). Safe to call twice."""
        if getattr(self, "_closed", True):
            return
        self._closed = True
        try:
            if self._output_dir is not None:
                self._write_derived_types(self._output_dir)
                self._write_replay_config(self._output_dir, end_s=self._time_s)
        finally:
            self._close_sumo()

    def _close_sumo(self) -> None:
        try:
            libsumo.close()
        finally:
            if self in _open:
                _open.remove(self)

    def __enter__(self) -> Traffic:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _write_derived_types(self, out: Path) -> None:
        """Write the private types SUMO made ("ego@ego" when the twin's size differs from its type)."""
        vt = libsumo.vehicletype
        lines = []
        for tid in vt.getIDList():
            if "@" not in tid:
                continue
            lines.append(
                f'    <vType id="{tid}" vClass="{vt.getVehicleClass(tid)}" length="{vt.getLength(tid)!r}" '
                f'width="{vt.getWidth(tid)!r}" height="{vt.getHeight(tid)!r}" minGap="{vt.getMinGap(tid)!r}"/>'
            )
        body = "\n".join(lines)
        (out / DERIVED_TYPES_FILE).write_text(
            f'<?xml version="1.0" encoding="UTF-8"?>\n<additional>\n{body}\n</additional>\n', encoding="utf-8"
        )

    def _copy_inputs(self, out: Path, vtypes: Path) -> None:
        shutil.copyfile(self._net_path, out / self._net_path.name)
        shutil.copyfile(vtypes, out / VTYPE_FILE)
        (out / DERIVED_TYPES_FILE).write_text('<?xml version="1.0" encoding="UTF-8"?>\n<additional/>\n')

    def _write_replay_config(self, out: Path, *, end_s: float | None) -> None:
        end = "" if end_s is None else f'\n        <end value="{end_s!r}"/>'
        (out / REPLAY_FILE).write_text(
            f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Replays an ego-sim run: sumo-gui -c {REPLAY_FILE} (in this folder).
     SUMO's fcd-replay device moves every vehicle of {FCD_FILE} along its recorded
     trajectory: the ego twin ("ego") and its stand-in on a lane it overlaps ("ego.shadow")
     included. Recorded with seed {self._seed}. -->
<configuration>
    <input>
        <net-file value="{self._net_path.name}"/>
        <additional-files value="{VTYPE_FILE},{DERIVED_TYPES_FILE}"/>
    </input>
    <time>
        <begin value="0"/>{end}
        <step-length value="{self._dt!r}"/>
    </time>
    <processing>
        <collision.action value="warn"/>
        <collision.mingap-factor value="0"/>
        <time-to-teleport value="-1"/>
        <lanechange.duration value="{self._lane_change_duration_s!r}"/>
    </processing>
    <fcd_replay_device>
        <device.fcd-replay.files value="{FCD_FILE}"/>
    </fcd_replay_device>
    <report>
        <no-step-log value="true"/>
        <xml-validation value="never"/>
    </report>
</configuration>
""",
            encoding="utf-8",
        )
