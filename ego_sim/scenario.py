"""The paper's 16 scenarios: where the scenario cars start and how fast they go.

A scenario is one of Table 1's occupancy configurations, written in the
paper's column order N, NW, SW, W with T for free and F for occupied
(``FTFT``: a car ahead in the ego's lane, NW free, a car behind in the left
lane, W free). The ego car starts in the right lane (lane 0) at its band's
cruise speed; each occupied region gets one car.

Placement rule: every scenario car is put so that, if both it and the ego
kept their initial speeds, the car's centre would be at the centre of its
region (``ego_sim.regions.RegionGeometry``) at the moment of the first
decision, jittered by up to ``jitter_m`` along the road. The same geometry
decides occupancy, so a correct perception sees exactly the scenario's
configuration when the policy is first consulted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ego_sim import vtypes
from ego_sim.regions import RegionGeometry
from ego_sim.types import CONFIG_REGIONS, Band, EgoPose, RoadGeometry
from ego_sim.validate import check_config


@dataclass(frozen=True, slots=True)
class ScenarioCar:
    """A car placed at the start: ``x_m`` is its centre [m], ``speed_mps`` its constant desired speed."""

    id: str
    region: str
    lane: int
    x_m: float
    speed_mps: float


@dataclass(frozen=True, slots=True)
class Scenario:
    config: str
    band: Band
    ego_start: EgoPose
    ego_cruise_mps: float
    cars: tuple[ScenarioCar, ...]


def ego_start(road: RoadGeometry, lane: int, x_m: float, cruise_mps: float, ego_type: vtypes.VehicleType) -> EgoPose:
    """The ego at ``x_m`` [m] on the centre line of ``lane``, heading along the road at ``cruise_mps`` [m/s]."""
    return EgoPose(
        x_m=x_m,
        y_m=road.lane_center_y_m[lane],
        heading_rad=0.0,
        speed_mps=cruise_mps,
        yaw_rate_radps=0.0,
        length_m=ego_type.length_m,
        width_m=ego_type.width_m,
    )


def paper_scenario(
    config: str,
    band: Band,
    road: RoadGeometry,
    rng: np.random.Generator,
    *,
    geometry: RegionGeometry | None = None,
    first_decision_s: float = 1.0,
    ego_start_x_m: float = 80.0,
    jitter_m: float = 2.0,
    ego_type: vtypes.VehicleType | None = None,
    placement: str = "centre",
) -> Scenario:
    """Build scenario ``config`` in speed band ``band`` on ``road``.

    Args:
        rng: the episode's ``"scenario"`` stream; it draws each car's speed
            (uniform in the band) and its jitter, in the fixed order of ``CONFIG_REGIONS``.
        first_decision_s: when the policy is first consulted [s].
        ego_start_x_m: the ego's start, measured from the road's start [m].
        jitter_m: half-width of the uniform placement jitter along the road [m].
        ego_type: the ego's vehicle type (its size); default: the project road's.
        placement: ``"centre"`` (above), or ``"uniform"``: each car's centre at the first decision uniform
            over its whole region (:func:`uniform_extent_m`), redrawn until no two cars in a lane overlap
            at the start or at the first decision.
    """
    check_config(config)
    geometry = geometry or RegionGeometry()
    ego_type = ego_type or vtypes.ego()
    if road.n_lanes < 2:
        raise ValueError("the paper's scenarios need a road with two lanes")
    low, high = band.speed_mps
    cruise = band.ego_cruise_mps
    x0 = road.x_start_m + ego_start_x_m
    ego = ego_start(road, 0, x0, cruise, ego_type)
    if placement == "uniform":
        return Scenario(config, band, ego, cruise, _uniform(config, band, x0, rng, geometry, first_decision_s, ego))
    cars = []
    for letter, region in zip(config, CONFIG_REGIONS, strict=True):
        speed = float(rng.uniform(low, high))
        jitter = float(rng.uniform(-jitter_m, jitter_m))
        if letter == "T":
            continue
        # Where the car must start so that it sits at its region's centre at first_decision_s.
        drift_m = (cruise - speed) * first_decision_s
        x = x0 + geometry.center_x_m(region) + jitter + drift_m
        lane = 0 if region == "N" else 1
        cars.append(ScenarioCar(id=f"car_{region}", region=region, lane=lane, x_m=x, speed_mps=speed))
    return Scenario(config=config, band=band, ego_start=ego, ego_cruise_mps=cruise, cars=tuple(cars))


UNIFORM_MAX_TRIES = 1000
"""Draws of a uniform placement before giving up on one without overlapping cars."""
DECEL_LIMIT_MPS2 = 7.0
"""The ego's strongest braking (``DriverConfig.decel_max_mps2``) [m/s^2]."""


def uniform_extent_m(
    region: str, geometry: RegionGeometry, ego: EgoPose, car_length_m: float, closing_mps: float
) -> tuple[float, float]:
    """Where a car's centre may be at the first decision, relative to the ego's centre [m]: the whole region,
    inset 0.1 m from its borders; in N no nearer than the ego can still stop behind it at its braking limit
    (1 m bumper gap plus the closing speed's braking distance), since a car overlapping the ego is no scene."""
    inset = 0.1
    g = geometry
    if region == "N":
        gap_m = 1.0 + max(closing_mps, 0.0) ** 2 / (2 * DECEL_LIMIT_MPS2)
        return (ego.length_m + car_length_m) / 2 + gap_m, g.ahead_m - inset
    if region == "NW":
        return g.beside_half_m + inset, g.ahead_m - inset
    if region == "W":
        return -g.beside_half_m + inset, g.beside_half_m - inset
    return -g.behind_m + inset, -g.beside_half_m - inset  # SW


def _uniform(
    config: str,
    band: Band,
    x0: float,
    rng: np.random.Generator,
    geometry: RegionGeometry,
    first_decision_s: float,
    ego: EgoPose,
) -> tuple[ScenarioCar, ...]:
    low, high = band.speed_mps
    car_length_m = vtypes.car().length_m
    for _ in range(UNIFORM_MAX_TRIES):
        cars = []
        for letter, region in zip(config, CONFIG_REGIONS, strict=True):
            speed = float(rng.uniform(low, high))
            u = float(rng.uniform())
            if letter == "T":
                continue
            lo, hi = uniform_extent_m(region, geometry, ego, car_length_m, ego.speed_mps - speed)
            at_decision_m = lo + (hi - lo) * u
            x = x0 + at_decision_m + (ego.speed_mps - speed) * first_decision_s
            cars.append(
                ScenarioCar(id=f"car_{region}", region=region, lane=0 if region == "N" else 1, x_m=x, speed_mps=speed)
            )
        if not _overlap(cars, car_length_m, first_decision_s):
            return tuple(cars)
    raise ValueError(f"no uniform placement of {config} without overlapping cars in {UNIFORM_MAX_TRIES} draws")


def _overlap(cars: list[ScenarioCar], length_m: float, first_decision_s: float, margin_m: float = 1.0) -> bool:
    """Two cars of a lane closer than a car length and ``margin_m`` at the start or at the first decision."""
    for i, a in enumerate(cars):
        for b in cars[i + 1 :]:
            if a.lane != b.lane:
                continue
            for t in (0.0, first_decision_s):
                if abs((a.x_m + a.speed_mps * t) - (b.x_m + b.speed_mps * t)) < length_m + margin_m:
                    return True
    return False
