"""Tracks -> occupancy of N, NW, W, SW for all 16 paper configurations, from synthetic lidar scans."""

from __future__ import annotations

import numpy as np
import pytest
from test_perception_synth import lidar_scan

from ego_sim.perception.clusters import cluster
from ego_sim.perception.occupancy import occupancy_from_tracks, perceive_vehicles
from ego_sim.perception.points import filter_points
from ego_sim.perception.tracking import Tracker
from ego_sim.regions import RegionGeometry, occupancy
from ego_sim.spec import ALL_CONFIGS
from ego_sim.types import LidarSpec, Occupancy, Track

SPEC = LidarSpec()
GEOM = RegionGeometry()
W = 3.2
# The paper's code order is N, NW, SW, W; the lateral offset of each region's lane.
REGION_Y = {"N": 0.0, "NW": W, "SW": W, "W": W}


def _cars_for(config: str) -> list[tuple[float, float]]:
    return [
        (GEOM.center_x_m(region), REGION_Y[region])
        for region, flag in zip(("N", "NW", "SW", "W"), config, strict=True)
        if flag == "F"
    ]


@pytest.mark.parametrize("config", ALL_CONFIGS)
def test_occupancy_of_every_paper_configuration(config: str) -> None:
    rng = np.random.default_rng(sum(map(ord, config)))
    cars = np.array(_cars_for(config), dtype=float).reshape(-1, 2)
    # The other cars drive 1-3 m/s slower or faster than the ego for 1 s of scans.
    vrel = np.column_stack([rng.uniform(-3.0, 1.0, len(cars)), np.zeros(len(cars))])
    tracker = Tracker(0.1)
    tracks: list[Track] = []
    for k in range(11):
        pts = lidar_scan(SPEC, cars + vrel * (k * 0.1), rng)
        tracks = perceive_vehicles(pts, tracker, k * 0.1, 7, ego_speed_mps=5.0)
    occ = occupancy_from_tracks(tracks, W, GEOM, left_lane_exists=True, right_lane_exists=False)
    assert occ.config() == config
    truth = occupancy(cars + vrel, W, GEOM, left_lane_exists=True, right_lane_exists=False)
    assert occ == truth
    assert len(tracks) == config.count("F")


def test_no_left_lane_means_left_regions_free() -> None:
    tracks = [Track(0, 0.0, W, 0.0, 0.0, 2.0), Track(1, 18.0, 0.0, -2.0, 0.0, 2.0)]
    occ = occupancy_from_tracks(tracks, W, GEOM, left_lane_exists=False, right_lane_exists=True)
    assert occ.fluents() == {"free_N": False, "free_NW": True, "free_W": True, "free_SW": True}
    occ2 = occupancy_from_tracks(tracks, W, GEOM, left_lane_exists=True, right_lane_exists=True)
    assert occ2.fluents() == {"free_N": False, "free_NW": True, "free_W": False, "free_SW": True}


def test_right_side_regions_when_the_ego_overtakes() -> None:
    tracks = [Track(0, 2.0, -W, 0.0, 0.0, 1.0), Track(1, -12.0, -W, 0.0, 0.0, 1.0)]
    occ = occupancy_from_tracks(tracks, W, GEOM, left_lane_exists=False, right_lane_exists=True)
    assert (occ.free_E, occ.free_SE, occ.free_NE) == (False, False, True)


def test_young_tracks_are_ignored() -> None:
    tracks = [Track(0, 18.0, 0.0, 0.0, 0.0, 0.1), Track(1, 0.0, W, 0.0, 0.0, 0.6)]
    occ = occupancy_from_tracks(tracks, W, GEOM, left_lane_exists=True, right_lane_exists=True, min_age_s=0.5)
    assert (occ.free_N, occ.free_W) == (True, False)
    assert occupancy_from_tracks([], W, GEOM, left_lane_exists=True, right_lane_exists=True) == Occupancy()


def test_perceive_vehicles_chains_the_steps() -> None:
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    t1, t2 = Tracker(0.1), Tracker(0.1)
    for k in range(3):
        cars = np.array([[18.0 - 0.2 * k, 0.0]])
        a = perceive_vehicles(lidar_scan(SPEC, cars, rng_a), t1, k * 0.1, 5, ego_speed_mps=4.0)
        pts = lidar_scan(SPEC, cars, rng_b)
        b = t2.update(cluster(filter_points(pts), 5), k * 0.1, ego_speed_mps=4.0, azimuth_step_deg=1.0)
    assert a == b
    assert len(a) == 1
