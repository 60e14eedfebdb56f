"""Lidar point filtering: the ground, the ego's own body and far points are dropped.

Point clouds come from the analytic box ray cast of ``test_perception_synth`` (no simulator).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_perception_synth import lidar_scan

from ego_sim.errors import UserError
from ego_sim.perception import points
from ego_sim.types import LidarSpec

SPEC = LidarSpec()


def test_filter_drops_ground_and_ego_body() -> None:
    pts = lidar_scan(SPEC, [], np.random.default_rng(0))
    assert len(pts) > 2000  # road and roof hits
    assert np.any(np.abs(pts[:, 2]) < 0.3)
    roof = (np.abs(pts[:, 0]) < 2.25) & (np.abs(pts[:, 1]) < 0.9) & (pts[:, 2] > 1.2)
    assert roof.sum() > 50  # the lidar sees the ego's own roof
    assert len(points.filter_points(pts)) == 0


def test_filter_keeps_only_car_points() -> None:
    cars = [(18.0, 0.0), (0.0, 3.2), (-13.0, 3.2)]
    kept = points.filter_points(lidar_scan(SPEC, cars, np.random.default_rng(0)))
    assert len(kept) > 100
    inside = np.zeros(len(kept), dtype=bool)
    for cx, cy in cars:
        inside |= (np.abs(kept[:, 0] - cx) <= 2.25 + 0.35) & (np.abs(kept[:, 1] - cy) <= 0.9 + 0.35)
    assert inside.all()


def test_filter_options_and_bad_input() -> None:
    pts = np.array([[5.0, 0.0, 0.2], [5.0, 0.0, 0.5], [1.0, 0.0, 1.6], [70.0, 0.0, 1.0], [5.0, 0.0, 3.5]])
    assert points.filter_points(pts).tolist() == [[5.0, 0.0, 0.5]]
    assert len(points.filter_points(pts, ground_z_m=0.1, ego_box=points.EgoBox(0, 0, 0, 0, 0))) == 3
    assert points.filter_points(np.zeros((0, 3))).shape == (0, 3)
    with pytest.raises(UserError):
        points.filter_points(np.zeros((4, 2)))
