"""What-if traffic planned without SUMO: where the filling cars go, how fast they start, when inflow cars come.

Pure (numpy, no ``libsumo``): :class:`~ego_sim.traffic.sim.Traffic` reads the
car type's parameters from SUMO (:class:`CarType`), asks this module for a
plan and inserts what it says.

Facts about SUMO the plan relies on:

* Krauss' car-following (the ``car`` type's model) drives no faster than its
  safe speed ``v_safe = -tau b + sqrt((tau b)^2 + v_l^2 + 2 b g)`` behind a
  leader at speed ``v_l`` with a gap ``g`` net of minGap (``b`` the
  deceleration, ``tau`` the reaction time); a car inserted faster than that
  brakes hard in its first step.
* Cars standing bumper to bumper keep minGap between them, so a lane holds at
  most ``1000 / (length + minGap)`` cars per km (jam density).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ego_sim.errors import UserError
from ego_sim.types import EgoPose, RoadGeometry

FILL_PREFIX = "fill"
"""Ids of the cars that fill the road at the start: ``fill.<lane>.<n>``."""
INFLOW_PREFIX = "flow"
"""Ids of the cars that enter at the road's start: ``flow.<lane>.<n>``."""

HEADWAY_SPREAD = (0.5, 1.5)
"""Inflow headways are uniform in this range times the mean headway."""
SAFE_SPEED_MARGIN = 0.95
"""A filling car starts at no more than this fraction of its safe speed."""


@dataclass(frozen=True, slots=True)
class CarType:
    """The parameters of SUMO's ``car`` type that the plan needs.

    Attributes:
        length_m: bumper to bumper [m].
        min_gap_m: the gap a standing car keeps to its leader [m].
        decel_mps2: the deceleration Krauss plans with [m/s^2].
        tau_s: the driver's reaction time [s].
    """

    length_m: float
    min_gap_m: float
    decel_mps2: float
    tau_s: float

    @property
    def jam_density_veh_per_km(self) -> float:
        """Cars per km of one lane standing minGap apart [veh/km]."""
        return 1000.0 / (self.length_m + self.min_gap_m)


@dataclass(frozen=True, slots=True)
class PlannedCar:
    """A car to insert: its centre at ``x_m`` [m] on ``lane``, starting at ``speed_mps``, wanting ``desired_mps``."""

    id: str
    lane: int
    x_m: float
    speed_mps: float
    desired_mps: float


@dataclass(frozen=True, slots=True)
class InflowCar:
    """A car to add at the start of ``lane`` now, wanting ``desired_mps`` [m/s]."""

    id: str
    lane: int
    desired_mps: float


def check_flow(density_veh_per_km_per_lane: float, speed_range_mps: tuple[float, float], car: CarType) -> None:
    """Refuse a density outside (0, jam density) or a speed range not 0 < low <= high.

    Raises:
        UserError: where="add_flows".
    """
    lo, hi = (float(v) for v in speed_range_mps)
    if not 0 < lo <= hi:
        raise UserError(f"speed range must satisfy 0 < low <= high, got {speed_range_mps}", where="add_flows")
    if not 0 < density_veh_per_km_per_lane < car.jam_density_veh_per_km:
        raise UserError(
            f"density must be in (0, {car.jam_density_veh_per_km:.0f}) veh/km/lane (jam density of "
            f"{car.length_m} m cars {car.min_gap_m} m apart), got {density_veh_per_km_per_lane}",
            where="add_flows",
        )


def krauss_safe_speed_mps(gap_m: float, leader_speed_mps: float, car: CarType) -> float:
    """Krauss' safe speed [m/s] behind a leader at ``leader_speed_mps``, ``gap_m`` net of minGap (negative = 0)."""
    b, tau = car.decel_mps2, car.tau_s
    return -tau * b + math.sqrt((tau * b) ** 2 + leader_speed_mps**2 + 2 * b * max(gap_m, 0.0))


@dataclass(frozen=True, slots=True)
class EgoStart:
    """How the ego may start among the filling cars.

    Attributes:
        blind_s: how long it drives before it first reacts to the car ahead [s] (its first decision).
        accel_mps2: how fast it may speed up meanwhile [m/s^2].
    """

    blind_s: float = 0.0
    accel_mps2: float = 0.0


def safe_ego_speed_mps(
    gap_m: float, leader_speed_mps: float, wanted_mps: float, car: CarType, start: EgoStart
) -> float:
    """The fastest the ego may start [m/s] ``gap_m`` (net of minGap) behind a leader at ``leader_speed_mps``.

    As SUMO inserts a car no faster than it can follow (Krauss' safe speed, :data:`SAFE_SPEED_MARGIN`),
    with the ego's blind time added to the reaction time and its speed-up over that time taken off:
    driving on for ``start.blind_s`` and then braking at the car type's deceleration, it stops
    behind a leader that brakes as hard. At most ``wanted_mps``, at least 0.
    """
    blind_s, accel = start.blind_s, start.accel_mps2
    slower = CarType(car.length_m, car.min_gap_m, car.decel_mps2, car.tau_s + blind_s)
    v_safe = SAFE_SPEED_MARGIN * krauss_safe_speed_mps(gap_m - accel * blind_s**2 / 2, leader_speed_mps, slower)
    return float(min(wanted_mps, max(0.0, v_safe - accel * blind_s)))


def plan_fill(
    road: RoadGeometry,
    density_veh_per_km_per_lane: float,
    speed_range_mps: tuple[float, float],
    rng: np.random.Generator,
    car: CarType,
    *,
    ego: EgoPose | None,
    ego_clearance_m: float,
    ego_start: EgoStart | None = None,
) -> tuple[list[PlannedCar], float | None]:
    """The cars that fill the road at the start, lane by lane, front to back, and the ego's start speed.

    On each lane, cars one mean spacing (1000 / density m) apart, each
    shifted by a random amount (at most a quarter spacing, and never so much
    that two could touch), lanes staggered by a fraction of the spacing; none
    whose centre is within ``ego_clearance_m`` [m] (along x) of ``ego``; none
    starting faster than :data:`SAFE_SPEED_MARGIN` x Krauss' safe speed
    behind the car ahead (or the ego, on its lane). Desired speeds are
    uniform in ``speed_range_mps`` [m/s]. Draws from ``rng`` in a fixed
    order: one lane offset, then per lane the shifts and the desired speeds.

    The ego's start speed (None without ``ego``): its own speed, or less where the car ahead of
    it is too close for that (:func:`safe_ego_speed_mps` with ``ego_start``); the cars behind it
    follow it at that speed.
    """
    start = ego_start or EgoStart()
    ego_speed: float | None = None if ego is None else max(ego.speed_mps, 0.0)
    lo, hi = (float(v) for v in speed_range_mps)
    length_m, min_gap_m = car.length_m, car.min_gap_m
    spacing_m = 1000.0 / density_veh_per_km_per_lane
    jitter_m = max(0.0, min(0.25 * spacing_m, (spacing_m - length_m - min_gap_m - 0.5) / 2))
    n_lanes = road.n_lanes
    base_m = float(rng.uniform(0.0, spacing_m))
    lowest_m, highest_m = road.x_start_m + length_m, road.x_end_m - length_m
    plan: list[PlannedCar] = []
    for lane in range(n_lanes):
        first_m = lowest_m + (base_m + lane * spacing_m / n_lanes) % spacing_m
        centres = np.arange(first_m, highest_m, spacing_m)
        centres = np.clip(centres + rng.uniform(-jitter_m, jitter_m, size=centres.size), lowest_m, highest_m)
        speeds = rng.uniform(lo, hi, size=centres.size)
        lead_rear_m, lead_speed = math.inf, 0.0
        ego_ahead = ego is not None and road.lane_of(ego.y_m) == lane  # the ego leads the cars behind it
        for x_m, v_des in zip(centres[::-1], speeds[::-1], strict=True):
            if ego is not None and abs(x_m - ego.x_m) < ego_clearance_m:
                continue
            if ego is not None and ego_ahead and x_m < ego.x_m:
                ego_speed = _ego_speed(ego, lead_rear_m, lead_speed, car, start)
                lead_rear_m, lead_speed = ego.x_m - ego.length_m / 2, ego_speed
                ego_ahead = False
            gap_m = lead_rear_m - (x_m + length_m / 2) - min_gap_m
            v0 = float(min(v_des, SAFE_SPEED_MARGIN * krauss_safe_speed_mps(gap_m, lead_speed, car)))
            plan.append(PlannedCar(f"{FILL_PREFIX}.{lane}.{len(plan)}", lane, float(x_m), v0, float(v_des)))
            lead_rear_m, lead_speed = float(x_m) - length_m / 2, v0
        if ego is not None and ego_ahead:  # no car behind the ego on its lane
            ego_speed = _ego_speed(ego, lead_rear_m, lead_speed, car, start)
    return plan, ego_speed


def _ego_speed(ego: EgoPose, lead_rear_m: float, lead_speed_mps: float, car: CarType, start: EgoStart) -> float:
    gap_m = lead_rear_m - (ego.x_m + ego.length_m / 2) - car.min_gap_m
    return safe_ego_speed_mps(gap_m, lead_speed_mps, max(ego.speed_mps, 0.0), car, start)


class Inflow:
    """Each lane's inflow at its start, keeping the density at the mean desired speed.

    Arrivals come at the rate density x mean desired speed per lane, with
    headways uniform in :data:`HEADWAY_SPREAD` x the mean; an arrival is
    dropped while the lane's previous inflow car still waits for room (until
    :meth:`departed` says SUMO inserted it). Desired speeds are uniform in
    ``speed_range_mps`` [m/s]. Draws from ``rng``: first one headway per lane,
    then per arrival its desired speed and the next headway.
    """

    def __init__(
        self,
        n_lanes: int,
        density_veh_per_km_per_lane: float,
        speed_range_mps: tuple[float, float],
        rng: np.random.Generator,
        *,
        start_s: float,
    ) -> None:
        lo, hi = (float(v) for v in speed_range_mps)
        self._speed_range_mps = (lo, hi)
        self._headway_mean_s = 1000.0 / (density_veh_per_km_per_lane * ((lo + hi) / 2))
        self._rng = rng
        self._next_s = [start_s + self._headway_s() for _ in range(n_lanes)]
        self._count = 0
        self._pending: dict[int, str] = {}  # lane -> id of its inflow car SUMO has not inserted yet

    def _headway_s(self) -> float:
        return self._headway_mean_s * float(self._rng.uniform(*HEADWAY_SPREAD))

    def due(self, time_s: float) -> list[InflowCar]:
        """The cars to add at ``time_s`` [s] (at most one a lane); they count as waiting until :meth:`departed`."""
        cars: list[InflowCar] = []
        for lane, due_s in enumerate(self._next_s):
            if due_s > time_s + 1e-9:
                continue
            speed = float(self._rng.uniform(*self._speed_range_mps))
            self._next_s[lane] = due_s + self._headway_s()
            if lane in self._pending:
                continue  # the lane's entry is still blocked: this arrival is dropped
            vid = f"{INFLOW_PREFIX}.{lane}.{self._count}"
            self._count += 1
            self._pending[lane] = vid
            cars.append(InflowCar(vid, lane, speed))
        return cars

    def departed(self, ids: Iterable[str]) -> None:
        """SUMO inserted these vehicles: their lanes' entries are free again."""
        if self._pending:
            gone = set(ids)
            if gone:
                self._pending = {k: v for k, v in self._pending.items() if v not in gone}
