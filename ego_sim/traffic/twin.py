"""The ego car's SUMO twin, kept where MuJoCo puts the ego, and its shadow on a lane it overlaps.

Facts about SUMO this relies on:

* ``vehicle.moveToXY(..., keepRoute=2)`` puts a vehicle at any x, y (mapped to
  the nearest lane, with a lateral offset) during the next step; followers
  compute their speed from the speed set with ``setSpeed``. SUMO puts the
  vehicle on the lane under its front bumper.
* SUMO reads a negative commanded speed as "give control back to the driver".
* With SUMO's standard (non-sublane) model a vehicle is on exactly one lane:
  a car in the next lane does not see a twin that overlaps its lane only
  partly. SUMO's own remedies cost too much per step in dense traffic: the
  sublane model about 10x, and continuous lane changing
  (``--lanechange.duration`` > 0, which gives a vehicle a "shadow" on the lane
  it overlaps) about 5x, because SUMO then checks collisions between all pairs
  of vehicles on a lane. So the bridge keeps its own shadow: while the twin
  overlaps a neighbouring lane, a second vehicle ``ego.shadow`` of the twin's
  size is kept on that lane beside it, at the same front-bumper x and speed;
  drivers there brake for it and do not change lanes into it. It is never
  returned by :meth:`Traffic.step`, and SUMO collisions with it are dropped
  (it is a stand-in, not a body: the MuJoCo contacts judge real crashes). Its
  type ``ego.shadow`` is a copy of ``ego`` (the same size and parameters, so
  drivers treat it exactly as the twin) with the parameter
  ``has.fcd.device=false``: it is not in the FCD output, so a replay of that
  output shows only bodies (see :mod:`~ego_sim.traffic.replay`). SUMO's
  collision output does list it when a car overlaps it.
* A vehicle whose size is set with ``setLength``/``setWidth`` gets a private
  copy of its type, ``<type>@<vehicle id>`` (``ego@ego``), which SUMO's
  outputs then name.
"""

from __future__ import annotations

import math

import libsumo

from ego_sim.errors import EpisodeError, UserError
from ego_sim.traffic.conventions import (
    EGO_ID,
    EGO_TYPE,
    LC_MODE_DEFAULT,
    LC_MODE_KEEP_LANE,
    ROUTE_ID,
    SHADOW_ID,
    SHADOW_TYPE,
    SPEED_MODE_DEFAULT,
    SPEED_MODE_UNCHECKED,
    front_from_centre,
    sumo_angle_from_heading,
)
from ego_sim.types import EgoPose, RoadGeometry


def overlapped_lane(road: RoadGeometry, pose: EgoPose, length_m: float, width_m: float) -> int | None:
    """The lane other than the twin's that a ``length_m`` x ``width_m`` footprint at ``pose`` reaches deepest into.

    The twin's lane is the one under its front bumper (SUMO's choice). None
    when the footprint stays within that lane (or reaches only off the road).
    """
    h = pose.heading_rad
    c, s = math.cos(h), math.sin(h)
    twin_lane = road.lane_of(pose.y_m + length_m / 2 * s)
    half_y_m = length_m / 2 * abs(s) + width_m / 2 * abs(c)  # half the footprint's y extent
    low, high = pose.y_m - half_y_m, pose.y_m + half_y_m
    best, best_depth = None, 0.0
    half_w = road.lane_width_m / 2  # each lane's borders: its centre -+ half_w (road.lane_borders_y_m, inlined)
    for lane, centre in enumerate(road.lane_center_y_m):
        if lane == twin_lane:
            continue
        depth = min(high, centre + half_w) - max(low, centre - half_w)
        if depth > best_depth:
            best, best_depth = lane, depth
    return best


class EgoTwin:
    """The twin (id and type ``"ego"``) in a running SUMO, and its shadow (id and type ``"ego.shadow"``).

    SUMO never changes the twin's lane or speed: only :meth:`move` moves it.
    """

    def __init__(self, road: RoadGeometry) -> None:
        self._road = road
        self.added = False
        self.pose: EgoPose | None = None  # the last pose the twin was moved to
        self._length_m = 0.0
        self._width_m = 0.0
        self._size_custom = False  # the pose's footprint differs from the type's: SUMO made "ego@ego"
        self._shadow_lane: int | None = None  # lane of the shadow, None when there is none
        self.released = False  # SUMO's own models drive the twin (release); move does nothing then

    def release(self, cruise_mps: float) -> None:
        """Hand the twin to SUMO's own models (Krauss, LC2013) with desired speed ``cruise_mps`` [m/s]; from
        now on :meth:`move` leaves it alone and the MuJoCo car follows it (the ``sumo`` policy)."""
        if not self.added:
            raise UserError("the ego twin is not in SUMO yet", where="release_ego", hint="call add_ego first")
        vehicle = libsumo.vehicle
        try:
            vehicle.setSpeedMode(EGO_ID, SPEED_MODE_DEFAULT)
            vehicle.setLaneChangeMode(EGO_ID, LC_MODE_DEFAULT)
            vehicle.setMaxSpeed(EGO_ID, float(cruise_mps))
            vehicle.setSpeed(EGO_ID, -1.0)  # negative: SUMO's driver decides the speed
        except libsumo.TraCIException as exc:
            raise UserError(f"SUMO refused to drive the ego twin: {exc}", where="release_ego") from exc
        self.released = True

    def add(self, pose: EgoPose) -> None:
        """Insert the twin at ``pose`` with the pose's footprint (it is placed exactly by the first :meth:`move`).

        Raises:
            UserError: already added, off the road, or SUMO refuses it.
        """
        if self.added:
            raise UserError("the ego twin was already added", where="add_ego")
        road = self._road
        length_m = float(pose.length_m)
        front_m = pose.x_m + length_m / 2 - road.x_start_m
        if not length_m <= front_m <= road.length_m:
            raise UserError(f"ego x = {pose.x_m} m is off the road", where="add_ego")
        vehicle = libsumo.vehicle
        try:
            vehicle.add(
                EGO_ID,
                ROUTE_ID,
                typeID=EGO_TYPE,
                depart="now",
                departLane=str(max(road.lane_of(pose.y_m), 0)),
                departPos=repr(front_m),
                departSpeed=repr(max(float(pose.speed_mps), 0.0)),
            )
            self._size_custom = not (
                math.isclose(length_m, libsumo.vehicletype.getLength(EGO_TYPE))
                and math.isclose(pose.width_m, libsumo.vehicletype.getWidth(EGO_TYPE))
            )
            if self._size_custom:
                vehicle.setLength(EGO_ID, length_m)
                vehicle.setWidth(EGO_ID, float(pose.width_m))
            vehicle.setSpeedMode(EGO_ID, SPEED_MODE_UNCHECKED)
            vehicle.setLaneChangeMode(EGO_ID, LC_MODE_KEEP_LANE)
            libsumo.vehicletype.copy(EGO_TYPE, SHADOW_TYPE)
            # SUMO equips a vehicle with an FCD device (which writes its FCD output) unless its type's
            # parameter says not to; devices are assigned when a vehicle is built, so it is set here.
            libsumo.vehicletype.setParameter(SHADOW_TYPE, "has.fcd.device", "false")
        except libsumo.TraCIException as exc:
            raise UserError(f"SUMO refused the ego twin: {exc}", where="add_ego") from exc
        self.added = True
        self._length_m = length_m
        self._width_m = float(pose.width_m)

    def move(self, pose: EgoPose) -> None:
        """Put the twin at ``pose`` (centre, heading, speed) for the next step, and its shadow beside it.

        The twin's front bumper goes to the pose's centre plus half the length
        along the heading; its speed is the pose's forward speed, floored at 0.

        Raises:
            UserError: the twin was not added.
            EpisodeError: the twin is no longer in SUMO, or SUMO cannot place it.
        """
        if not self.added:
            raise UserError("the ego twin is not in SUMO yet", where="move_ego", hint="call add_ego first")
        if self.released:
            return
        h = pose.heading_rad
        fx, fy = front_from_centre(pose.x_m, pose.y_m, h, self._length_m)
        speed = max(float(pose.speed_mps), 0.0)
        self.pose = pose
        try:
            libsumo.vehicle.moveToXY(EGO_ID, "", 0, fx, fy, sumo_angle_from_heading(h), 2)
            libsumo.vehicle.setSpeed(EGO_ID, speed)
            self._place_shadow(pose, fx, speed)
        except libsumo.TraCIException as exc:
            raise EpisodeError(
                f"SUMO cannot place the ego twin at x={pose.x_m:.2f} m y={pose.y_m:.2f} m: {exc}"
            ) from exc

    def shadow_arrived(self) -> None:
        """SUMO removed the shadow (its front passed the end of the road)."""
        self._shadow_lane = None

    def _place_shadow(self, pose: EgoPose, front_x_m: float, speed_mps: float) -> None:
        road = self._road
        on_road = road.x_start_m + self._length_m <= front_x_m <= road.x_end_m
        lane = overlapped_lane(road, pose, self._length_m, self._width_m) if on_road else None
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
                typeID=SHADOW_TYPE,
                depart="now",
                departLane=str(lane),
                departPos=repr(front_x_m - road.x_start_m),
                departSpeed=repr(speed_mps),
            )
            if self._size_custom:
                vehicle.setLength(SHADOW_ID, self._length_m)
                vehicle.setWidth(SHADOW_ID, self._width_m)
            vehicle.setSpeedMode(SHADOW_ID, SPEED_MODE_UNCHECKED)
            vehicle.setLaneChangeMode(SHADOW_ID, LC_MODE_KEEP_LANE)
        self._shadow_lane = lane
        # keepRoute=1 with the edge and lane given: the shadow goes on that lane's centre line,
        # beside the twin, aligned with the road.
        vehicle.moveToXY(SHADOW_ID, road.edge_id, lane, front_x_m, road.lane_center_y_m[lane], 90.0, 1)
        vehicle.setSpeed(SHADOW_ID, speed_mps)
