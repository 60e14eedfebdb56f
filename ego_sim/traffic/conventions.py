"""SUMO's conventions the bridge relies on: names, mode bits and the angle convention.

Pure Python (no ``libsumo``), shared by the parts of the bridge
(:mod:`~ego_sim.traffic.sim`, :mod:`~ego_sim.traffic.twin`,
:mod:`~ego_sim.traffic.flows`, :mod:`~ego_sim.traffic.replay`).

Facts about SUMO the conversions rely on:

* SUMO reports a vehicle's position as the centre of its *front bumper*, and
  a lane position (``pos`` in the FCD output, ``departPos``) as the front
  bumper's distance from the lane's start; our records hold the centre of the
  bounding box.
* SUMO's angle is in degrees, 0 = north (+y), clockwise; ours is radians,
  0 = +x, counter-clockwise. heading_rad = radians(90 - angle).
* A lane's id is ``<edge id>_<index>``, index 0 the rightmost lane.
* A vehicle's desired speed is its speedFactor times the lane's speed limit.
"""

from __future__ import annotations

import math

EGO_ID = "ego"
"""The ego car's SUMO twin."""
SHADOW_ID = "ego.shadow"
"""The twin's stand-in on a lane it overlaps (see :mod:`ego_sim.traffic.twin`)."""
HIDDEN_IDS = frozenset((EGO_ID, SHADOW_ID))
"""Ids :meth:`Traffic.step` never returns."""

EGO_TYPE = "ego"  # defined in sumo_net/vtypes.add.xml
CAR_TYPE = "car"  # defined in sumo_net/vtypes.add.xml
SHADOW_TYPE = "ego.shadow"
"""A copy of ``ego`` made at run time for the shadow, so that outputs and the replay can tell it apart."""
ROUTE_ID = "road"  # defined in vtypes.add.xml: the one edge of the road

# SUMO lane-change mode bits (TraCI "change lane mode"): 0 = no lane change of SUMO's own
# (strategic, cooperative, speed gain, keep-right all off); 1621 is SUMO's default.
LC_MODE_KEEP_LANE = 0
LC_MODE_DEFAULT = 1621
# Bits 8-9 = 1: a lane change asked through TraCI avoids immediate collisions but ignores other drivers'
# safe gaps; no lane change of the car's own.
LC_MODE_TRACI_NO_COLLISION = 256
# SUMO speed mode bits: 0 = the commanded speed is taken as is, no safe-speed, acceleration or
# deceleration limit; 31 is SUMO's default (all checks on).
SPEED_MODE_UNCHECKED = 0
SPEED_MODE_DEFAULT = 31

_TWO_PI = 2.0 * math.pi


def lane_id(edge_id: str, lane: int) -> str:
    """SUMO's id of lane ``lane`` (0 = rightmost) of edge ``edge_id``."""
    return f"{edge_id}_{lane}"


def heading_from_sumo_angle(angle_deg: float) -> float:
    """SUMO angle (degrees, 0 = north, clockwise) -> heading (rad, 0 = +x, CCW) in (-pi, pi]."""
    h = math.radians(90.0 - angle_deg)
    return math.pi - (math.pi - h) % _TWO_PI


def sumo_angle_from_heading(heading_rad: float) -> float:
    """Heading (rad, 0 = +x, CCW) -> SUMO angle (degrees, 0 = north, clockwise) in [0, 360)."""
    return (90.0 - math.degrees(heading_rad)) % 360.0


def front_from_centre(x_m: float, y_m: float, heading_rad: float, length_m: float) -> tuple[float, float]:
    """SUMO's position (front bumper centre) [m] of a vehicle whose bounding box is centred at x, y [m]."""
    half = length_m / 2
    return x_m + half * math.cos(heading_rad), y_m + half * math.sin(heading_rad)


def centre_from_front(front_x_m: float, front_y_m: float, heading_rad: float, length_m: float) -> tuple[float, float]:
    """The bounding box's centre [m] of a vehicle SUMO reports at front_x, front_y (its front bumper) [m]."""
    half = length_m / 2
    return front_x_m - half * math.cos(heading_rad), front_y_m - half * math.sin(heading_rad)


def processing_options(lane_change_duration_s: float) -> dict[str, str]:
    """SUMO's processing options (name without "--" -> value) of every run and of its replay."""
    return {
        # A collision is actual contact of the bounding boxes, not an intrusion into minGap.
        "collision.mingap-factor": "0",
        # warn: the collision is reported (and written to the collision output); both vehicles
        # stay where they are, none is teleported or removed.
        "collision.action": "warn",
        "collision.check-junctions": "true",
        # Non-positive disables teleporting a vehicle stuck in a jam.
        "time-to-teleport": "-1",
        "lanechange.duration": repr(float(lane_change_duration_s)),
    }
