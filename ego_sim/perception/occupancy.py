"""Tracks -> the occupancy of the regions around the ego car (the MDP state).

The region boundaries are :mod:`ego_sim.regions`' own, the same geometry the
scenario builder uses to place the cars; this module only chooses which tracks
count and chains the lidar steps for the episode loop.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from ego_sim.perception.clusters import cluster
from ego_sim.perception.points import EgoBox, filter_points
from ego_sim.perception.tracking import Tracker
from ego_sim.regions import RegionGeometry, occupancy
from ego_sim.types import Occupancy, Track


def occupancy_from_tracks(
    tracks: Sequence[Track],
    lane_width_m: float,
    geometry: RegionGeometry,
    *,
    left_lane_exists: bool,
    right_lane_exists: bool,
    min_age_s: float = 0.0,
) -> Occupancy:
    """Occupancy of N, NW, W, SW (and NE, E, SE) from the tracks' ego-frame centres.

    Args:
        tracks: the tracker's confirmed tracks.
        lane_width_m: lane width [m].
        geometry: the region extents (:class:`ego_sim.regions.RegionGeometry`).
        left_lane_exists, right_lane_exists: whether there is a lane on that side of
            the ego's; regions on a side with no lane are free.
        min_age_s: tracks younger than this are ignored [s].
    """
    xy = np.array([[t.x_m, t.y_m] for t in tracks if t.age_s >= min_age_s], dtype=np.float64).reshape(-1, 2)
    return occupancy(xy, lane_width_m, geometry, left_lane_exists=left_lane_exists, right_lane_exists=right_lane_exists)


def perceive_vehicles(
    points_m: npt.ArrayLike,
    tracker: Tracker,
    time_s: float,
    rng_or_seed: int | np.random.Generator,
    *,
    ego_speed_mps: float = 0.0,
    ego_yaw_rate_radps: float = 0.0,
    ego_box: EgoBox | None = None,
    ground_z_m: float = 0.3,
    azimuth_step_deg: float = 1.0,
    car_length_m: float | None = None,
    car_width_m: float | None = None,
) -> list[Track]:
    """One lidar scan through the paper's steps: filter -> cluster -> track; returns the confirmed tracks.

    Args:
        points_m: (n, 3) ego-frame lidar points at ``time_s`` [m].
        tracker: the episode's :class:`~ego_sim.perception.tracking.Tracker` (updated in place).
        time_s: the scan's time [s].
        rng_or_seed: K-means' seed (an int, or a Generator drawn once per scan).
        ego_speed_mps, ego_yaw_rate_radps: the ego's odometry [m/s], [rad/s].
        ego_box, ground_z_m: see :func:`~ego_sim.perception.points.filter_points`.
        azimuth_step_deg: the lidar's horizontal resolution [deg] (clustering's link distance, the
            tracker's measurement noise across the line of sight).
        car_length_m, car_width_m: the other cars' footprint [m] (default: SUMO's ``car`` type).
    """
    kept = filter_points(points_m, ground_z_m=ground_z_m, ego_box=ego_box)
    centres = cluster(
        kept, rng_or_seed, car_length_m=car_length_m, car_width_m=car_width_m, azimuth_step_deg=azimuth_step_deg
    )
    return tracker.update(
        centres,
        time_s,
        ego_speed_mps=ego_speed_mps,
        ego_yaw_rate_radps=ego_yaw_rate_radps,
        azimuth_step_deg=azimuth_step_deg,
    )
