"""Safety figures of the ego computed on our side: crash kind, footprint time to collision, braking and jerk.

Pure functions of poses and vehicle states in the world frame (the road runs
along +x; see :class:`~ego_sim.types.RoadGeometry`); the recorder feeds them.
SUMO's own surrogate safety measures (TTC, DRAC, PET from its SSM device) are
in :mod:`ego_sim.traffic.ssm`.

Where each figure comes from:

* :func:`crash_kind`: the two cars' footprints (centre, heading, length and
  width: the ego's from MuJoCo, the other's from SUMO) at the step MuJoCo
  first reports their contact. Not the MuJoCo contact point: between two
  boxes it lands on a corner, and a straight rear-end with the cars 0.9 m
  apart sideways puts it at the ego's front corner, which read as "side".
* :func:`footprint_ttc`: the ego's MuJoCo pose and SUMO's car states, every
  step, constant speeds along the road.
* :class:`MotionMeter`: the ego's MuJoCo forward speed, every step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ego_sim.types import CrashKind, EgoPose, VehicleState

HARD_BRAKE_MPS2 = 4.0
"""A deceleration beyond this is a hard brake [m/s^2] (about 0.4 g; comfort studies put harsh braking at 3-4 m/s^2)."""


@dataclass(frozen=True, slots=True)
class _Box:
    x_m: float
    y_m: float
    heading_rad: float
    length_m: float
    width_m: float

    def half_extent(self, axis_rad: float) -> float:
        """Half the box's extent along the direction ``axis_rad`` [m]."""
        d = self.heading_rad - axis_rad
        return self.length_m / 2 * abs(math.cos(d)) + self.width_m / 2 * abs(math.sin(d))


def _box(v: EgoPose | VehicleState) -> _Box:
    return _Box(v.x_m, v.y_m, v.heading_rad, v.length_m, v.width_m)


def crash_kind(ego: EgoPose, other: VehicleState) -> CrashKind:
    """How two touching footprints met: ``"rear"``, ``"rear_struck"`` or ``"side"``.

    ``rear``: the ego's front ran into the other car (the other is ahead,
    across the ego's front face); ``rear_struck``: the other car ran into
    the ego's back; ``side``: across the ego's flank (a side-swipe, typically
    during a lane change).

    The face is the ego's axis of least penetration (the separating-axis
    test on the ego's axes): the boxes overlapped along the other axis
    before they touched, and the last axis to close is the one they met
    across. Contact is found at most one step after it begins, so the
    penetration along that axis is at most a step's relative travel.
    """
    e, o = _box(ego), _box(other)
    c, s = math.cos(e.heading_rad), math.sin(e.heading_rad)
    dx, dy = o.x_m - e.x_m, o.y_m - e.y_m
    along, across = c * dx + s * dy, -s * dx + c * dy
    pen_along_m = e.length_m / 2 + o.half_extent(e.heading_rad) - abs(along)
    pen_across_m = e.width_m / 2 + o.half_extent(e.heading_rad + math.pi / 2) - abs(across)
    if pen_along_m <= pen_across_m:
        return "rear" if along > 0 else "rear_struck"
    return "side"


def footprint_ttc(ego: EgoPose, vehicles: Sequence[VehicleState]) -> float:
    """Time to collision of the ego's footprint [s]: the smallest over every car whose path overlaps it.

    A car's path overlaps the ego's when their footprints' extents across
    the road overlap (during a lane change the ego's spans both lanes). The
    gap is bumper to bumper along the road, the closing speed the
    difference of the speeds along the road, both cars at constant speed; a
    car behind that is faster counts as well as a slower one ahead. ``inf``
    when no such car closes in; 0 when one already touches.
    """
    # _Box.half_extent along x (0 rad) and y (pi / 2) written out: this runs at every step for every car.
    cos, sin, half_pi = math.cos, math.sin, math.pi / 2
    h, e_half_l, e_half_w = ego.heading_rad, ego.length_m / 2, ego.width_m / 2
    e_x, e_y = ego.x_m, ego.y_m
    e_half_x = e_half_l * abs(cos(h)) + e_half_w * abs(sin(h))
    e_half_y = e_half_l * abs(cos(h - half_pi)) + e_half_w * abs(sin(h - half_pi))
    e_vx = ego.speed_mps * cos(h)
    best = math.inf
    for v in vehicles:
        vh, o_half_l, o_half_w = v.heading_rad, v.length_m / 2, v.width_m / 2
        if abs(v.y_m - e_y) >= e_half_y + (o_half_l * abs(cos(vh - half_pi)) + o_half_w * abs(sin(vh - half_pi))):
            continue  # side by side, their paths do not overlap
        dx = v.x_m - e_x
        gap_m = abs(dx) - e_half_x - (o_half_l * abs(cos(vh)) + o_half_w * abs(sin(vh)))
        if gap_m <= 0.0:
            return 0.0
        o_vx = v.speed_mps * cos(vh)
        closing_mps = e_vx - o_vx if dx > 0 else o_vx - e_vx
        if closing_mps > 1e-6:
            best = min(best, gap_m / closing_mps)
    return best


class MotionMeter:
    """The ego's braking and jerk from its forward speed, one sample per step.

    Acceleration and jerk are finite differences between consecutive samples
    (forward speed after each MuJoCo step, at the co-simulation step).
    Figures (all >= 0): ``max_decel_mps2``, ``max_jerk_mps3`` (largest
    absolute jerk), and ``hard_brakes``: the number of hard-braking events,
    each a run of consecutive steps decelerating beyond :data:`HARD_BRAKE_MPS2`.
    """

    def __init__(self, time0_s: float, speed0_mps: float) -> None:
        self._t = float(time0_s)
        self._v = float(speed0_mps)
        self._a: float | None = None
        self._braking = False
        self.max_decel_mps2 = 0.0
        self.max_jerk_mps3 = 0.0
        self.hard_brakes = 0

    def step(self, time_s: float, speed_mps: float) -> None:
        dt = time_s - self._t
        if not dt > 0:
            return
        a = (speed_mps - self._v) / dt
        self._t, self._v = float(time_s), float(speed_mps)
        self.max_decel_mps2 = max(self.max_decel_mps2, -a)
        if self._a is not None:
            self.max_jerk_mps3 = max(self.max_jerk_mps3, abs(a - self._a) / dt)
        self._a = a
        braking = -a > HARD_BRAKE_MPS2
        if braking and not self._braking:
            self.hard_brakes += 1
        self._braking = braking
