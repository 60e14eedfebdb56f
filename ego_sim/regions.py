"""The regions around the ego car (the paper's Fig. 2) and their occupancy.

One geometry serves both sides of the experiment: the scenario builder places
each scenario car at the centre of its region, and perception (or ground
truth) decides occupancy with the same boundaries.

Regions are laid out in the ego frame (x forward, y left) by the other car's
*centre*, relative to the ego's centre:

* lateral: the ego's own lane is ``|y| < lane_width/2``; the lane on the left
  is ``lane_width/2 <= y < 3*lane_width/2``; the lane on the right mirrors it.
* longitudinal, in the ego's own lane: N is ``0 < x <= ahead_m``.
* longitudinal, beside lanes: W (or E) is ``|x| <= beside_half_m``;
  NW (NE) is ``beside_half_m < x <= ahead_m``; SW (SE) is
  ``-behind_m <= x < -beside_half_m``.

``beside_half_m`` is one car length plus a margin: a car whose centre is
within it overlaps the ego longitudinally, or nearly so, and blocks a lane
change.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from ego_sim.types import FloatArray, Occupancy

REGIONS: tuple[str, ...] = tuple(f.name.removeprefix("free_") for f in fields(Occupancy))
"""Every region :class:`~ego_sim.types.Occupancy` reports: the paper's four and their mirror on the right."""


@dataclass(frozen=True, slots=True)
class RegionGeometry:
    """Extents of the regions [m]; see the module docstring."""

    ahead_m: float = 30.0
    beside_half_m: float = 6.0
    behind_m: float = 20.0

    def center_x_m(self, region: str) -> float:
        """Longitudinal offset of a region's centre from the ego's centre [m]."""
        mid_ahead = (self.beside_half_m + self.ahead_m) / 2
        mid_behind = -(self.beside_half_m + self.behind_m) / 2
        return {
            "N": mid_ahead,
            "NW": mid_ahead,
            "NE": mid_ahead,
            "W": 0.0,
            "E": 0.0,
            "SW": mid_behind,
            "SE": mid_behind,
        }[region]


def classify(
    xy_m: FloatArray | Sequence[tuple[float, float]], lane_width_m: float, geometry: RegionGeometry
) -> list[str | None]:
    """Region of each row of ``xy_m`` ((n, 2) ego-frame centres [m]; or a list of (x, y) pairs of floats)."""
    out: list[str | None] = []
    half = lane_width_m / 2
    # Python floats: the same values, faster.
    rows = xy_m if isinstance(xy_m, list) else np.asarray(xy_m, dtype=float).reshape(-1, 2).tolist()
    for x, y in rows:
        if abs(y) < half:
            side = ""
        elif half <= y < 3 * half:
            side = "W"
        elif -3 * half < y <= -half:
            side = "E"
        else:
            out.append(None)
            continue
        if side == "":
            out.append("N" if 0.0 < x <= geometry.ahead_m else None)
        elif abs(x) <= geometry.beside_half_m:
            out.append(side)
        elif geometry.beside_half_m < x <= geometry.ahead_m:
            out.append("N" + side)
        elif -geometry.behind_m <= x < -geometry.beside_half_m:
            out.append("S" + side)
        else:
            out.append(None)
    return out


def occupancy(
    xy_m: FloatArray | Sequence[tuple[float, float]],
    lane_width_m: float,
    geometry: RegionGeometry,
    *,
    left_lane_exists: bool = True,
    right_lane_exists: bool = True,
) -> Occupancy:
    """Occupancy of the regions given other cars' ego-frame centres ``xy_m`` ((n, 2) [m]).

    Regions on a side with no lane (off the road) are reported free: nothing
    can be there, and the policy's fluents say "free of cars".
    """
    taken = set(classify(xy_m, lane_width_m, geometry))
    if not left_lane_exists:
        taken -= _LEFT
    if not right_lane_exists:
        taken -= _RIGHT
    free = tuple([r not in taken for r in REGIONS])  # its fields, in REGIONS' order
    occ = _OCCUPANCIES.get(free)
    if occ is None:  # one of 2^7: made once (it is immutable), not at every sensor frame
        occ = _OCCUPANCIES[free] = Occupancy(*free)
    return occ


_LEFT, _RIGHT = frozenset({"NW", "W", "SW"}), frozenset({"NE", "E", "SE"})
_OCCUPANCIES: dict[tuple[bool, ...], Occupancy] = {}
