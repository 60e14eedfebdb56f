"""SUMO's other cars: inserting them (at an exact place and speed, or at the road's start) and commanding them.

Facts about SUMO this relies on:

* ``vehicle.moveTo`` inserts a vehicle that is still pending (added with
  ``depart="now"``) at once, without SUMO's insertion checks, and such a
  vehicle is not in the step's list of departed vehicles.
* A vehicle does not move in the step it is inserted, but one put in place
  with ``moveTo`` drives during that step.
* ``setMaxSpeed`` gives a vehicle a private copy of its type, ``<type>@<id>``,
  which the FCD output then names; ``setSpeedFactor`` does not.
* A negative commanded speed (``setSpeed``) hands control back to the driver.
"""

from __future__ import annotations

import libsumo

from ego_sim.errors import UserError
from ego_sim.traffic.conventions import (
    CAR_TYPE,
    HIDDEN_IDS,
    LC_MODE_KEEP_LANE,
    ROUTE_ID,
    SPEED_MODE_DEFAULT,
    SPEED_MODE_UNCHECKED,
    lane_id,
)
from ego_sim.traffic.flows import CarType, InflowCar
from ego_sim.types import RoadGeometry


def car_type(vtype: str = CAR_TYPE) -> CarType:
    """The parameters of a SUMO vehicle type that the flow planner needs, read from the running SUMO."""
    vt = libsumo.vehicletype
    return CarType(vt.getLength(vtype), vt.getMinGap(vtype), vt.getDecel(vtype), vt.getTau(vtype))


class Cars:
    """Puts cars into a running SUMO and keeps their ids.

    Args:
        road: the road.
        step_length_s: SUMO's step [s].
        lane_speed_mps: the lanes' speed limit [m/s] (desired speeds are set relative to it).
    """

    def __init__(self, road: RoadGeometry, step_length_s: float, lane_speed_mps: float) -> None:
        self._road = road
        self._dt = step_length_s
        self._lane_speed_mps = lane_speed_mps
        self._ids: set[str] = set()
        self._forced: list[str] = []  # inserted with moveTo since the last take_forced()

    def add(self, vid: str, *, lane: int, x_m: float, speed_mps: float, keep_lane: bool, vtype: str) -> None:
        """A scenario car: its centre at ``x_m`` [m] on ``lane``, at ``speed_mps`` [m/s], also its desired speed.

        Raises:
            UserError: a used id, no such lane or type, a negative speed, or off the road.
        """
        where = f"add_car({vid!r})"
        if vid in HIDDEN_IDS or vid in self._ids:
            raise UserError(f"vehicle id {vid!r} is already used", where=where)
        if not 0 <= lane < self._road.n_lanes:
            raise UserError(f"lane {lane} does not exist (the road has {self._road.n_lanes})", where=where)
        if not speed_mps >= 0:
            raise UserError(f"speed must be >= 0 m/s, got {speed_mps}", where=where)
        self.insert(vid, lane=lane, x_m=x_m, speed_mps=speed_mps, desired_mps=speed_mps, vtype=vtype, where=where)
        if keep_lane:
            libsumo.vehicle.setLaneChangeMode(vid, LC_MODE_KEEP_LANE)

    def insert(
        self, vid: str, *, lane: int, x_m: float, speed_mps: float, desired_mps: float, vtype: str, where: str
    ) -> None:
        """Insert a car now, forced (no insertion checks): after the next step its centre is at ``x_m`` [m].

        Raises:
            UserError: an unknown type, off the road, or SUMO refuses it.
        """
        try:
            length_m = libsumo.vehicletype.getLength(vtype)
        except libsumo.TraCIException as exc:
            raise UserError(f"unknown vehicle type {vtype!r}", where=where, hint="see sumo_net/vtypes.add.xml") from exc
        front_m = x_m + length_m / 2 - self._road.x_start_m  # lane position of the front bumper
        if not length_m <= front_m <= self._road.length_m:
            raise UserError(f"x = {x_m} m puts the car off the road", where=where)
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
            # The car drives during the step that inserts it: it is put one step's travel behind its target.
            libsumo.vehicle.moveTo(vid, lane_id(self._road.edge_id, lane), max(front_m - speed_mps * self._dt, 0.0))
        except libsumo.TraCIException as exc:
            raise UserError(f"SUMO refused the car: {exc}", where=where) from exc
        self._ids.add(vid)
        self._forced.append(vid)

    def enter(self, car: InflowCar) -> None:
        """Add an inflow car at the start of its lane; SUMO inserts it when the entry has room.

        departPos "base": its rear bumper at the lane's start; departSpeed "max": as fast as is
        safe, up to its desired speed.
        """
        libsumo.vehicle.add(
            car.id, ROUTE_ID, typeID=CAR_TYPE, depart="now", departLane=str(car.lane), departPos="base",
            departSpeed="max",
        )  # fmt: skip
        self._set_desired_speed(car.id, car.desired_mps)
        self._ids.add(car.id)

    def take_forced(self) -> list[str]:
        """The cars inserted with moveTo since the last call (SUMO does not list them as departed)."""
        forced, self._forced = self._forced, []
        return forced

    def set_desired_speed(self, vid: str, speed_mps: float) -> None:
        """A car's new desired speed [m/s] (its speed factor on the lanes' limit)."""
        self._set_desired_speed(vid, speed_mps)

    def _set_desired_speed(self, vid: str, speed_mps: float) -> None:
        libsumo.vehicle.setSpeedFactor(vid, max(float(speed_mps), 1e-3) / self._lane_speed_mps)

    @staticmethod
    def command_speed(vid: str, speed_mps: float | None, *, checked: bool) -> None:
        """Command a car's speed [m/s] from the next step on; None gives it back to its driver.

        Raises:
            UserError: SUMO refuses (an unknown id).
        """
        try:
            if speed_mps is None:
                libsumo.vehicle.setSpeedMode(vid, SPEED_MODE_DEFAULT)
                libsumo.vehicle.setSpeed(vid, -1.0)
            else:
                libsumo.vehicle.setSpeedMode(vid, SPEED_MODE_DEFAULT if checked else SPEED_MODE_UNCHECKED)
                libsumo.vehicle.setSpeed(vid, max(float(speed_mps), 0.0))
        except libsumo.TraCIException as exc:
            raise UserError(f"cannot command vehicle {vid!r}: {exc}", where="command_speed") from exc

    @staticmethod
    def change_lane(vid: str, lane: int, *, hold_s: float, mode: int | None = None) -> None:
        """Make a car change to ``lane`` now and keep it there for ``hold_s`` [s] (TraCI changeLane; it is
        carried out also for a car whose own lane changing is off). How long the move across takes is
        the run's ``--lanechange.duration``. ``mode``: the car's lane-change mode from now on.

        Raises:
            UserError: SUMO refuses (an unknown id or lane).
        """
        try:
            if mode is not None:
                libsumo.vehicle.setLaneChangeMode(vid, mode)
            libsumo.vehicle.changeLane(vid, int(lane), float(hold_s))
        except libsumo.TraCIException as exc:
            raise UserError(f"cannot make vehicle {vid!r} change lanes: {exc}", where="change_lane") from exc
