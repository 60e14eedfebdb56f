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
from ego_sim.spec import check_config
from ego_sim.types import CONFIG_REGIONS, Band, EgoPose, RoadGeometry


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
) -> Scenario:
    """Build scenario ``config`` in speed band ``band`` on ``road``.

    Args:
        rng: the episode's ``"scenario"`` stream; it draws each car's speed
            (uniform in the band) and its jitter, in the fixed order of ``CONFIG_REGIONS``.
        first_decision_s: when the policy is first consulted [s].
        ego_start_x_m: the ego's start, measured from the road's start [m].
        jitter_m: half-width of the uniform placement jitter along the road [m].
        ego_type: the ego's vehicle type (its size); default: the project road's.
    """
    check_config(config)
    geometry = geometry or RegionGeometry()
    ego_type = ego_type or vtypes.ego()
    if road.n_lanes < 2:
        raise ValueError("the paper's scenarios need a road with two lanes")
    low, high = band.speed_mps
    cruise = band.ego_cruise_mps
    x0 = road.x_start_m + ego_start_x_m
    ego = EgoPose(
        x_m=x0,
        y_m=road.lane_center_y_m[0],
        heading_rad=0.0,
        speed_mps=cruise,
        yaw_rate_radps=0.0,
        length_m=ego_type.length_m,
        width_m=ego_type.width_m,
    )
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
