"""Perception cost per frame / per scan on synthetic data (no simulator).

Prints milliseconds per ``detect_lanes`` on a 320x240 noisy frame and per
filter + cluster + track on a ~3000-point lidar scan of four cars (the paper's
N, NW, W, SW), plus the share of each lidar step. Run from the repository root::

    python bench/perception_speed.py [--repeats 200]

The full-sensor episode loop targets 10x real time with both sensors at 10 Hz,
i.e. at most 10 ms of wall time per simulated 0.1 s for everything; perception
should take a few ms of it.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _per_call_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(wall, process CPU) time per call [ms]; CPU time is the steadier figure on a shared machine."""
    fn()
    c0 = time.process_time()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1e3, (time.process_time() - c0) / repeats * 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--repeats", type=int, default=200, help="calls per timing (default 200)")
    args = parser.parse_args(argv)

    # The synthetic sensors live with the tests.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_perception_synth import lidar_scan, render_road

    from ego_sim.perception import clusters, lanes, points, tracking
    from ego_sim.types import CameraSpec, LidarSpec

    cam = CameraSpec()
    rng = np.random.default_rng(0)
    frames = [render_road(cam, rng, ego_offset_m=0.3 * k - 0.45, dash_phase_m=2.0 * k) for k in range(4)]
    i = iter(range(10**9))
    lane_ms = _per_call_ms(lambda: lanes.detect_lanes(frames[next(i) % 4], cam, 0.0), args.repeats)

    lidar = LidarSpec()
    cars = np.array([[18.0, 0.0], [18.0, 3.2], [0.0, 3.2], [-13.0, 3.2]])
    scans = [lidar_scan(lidar, cars + np.array([[-0.3 * k, 0.0]] * 4), rng) for k in range(10)]
    n_points = int(np.mean([len(s) for s in scans]))
    kept = [points.filter_points(s) for s in scans]
    centres = [clusters.cluster(k, 0) for k in kept]
    j = iter(range(10**9))
    filter_ms = _per_call_ms(lambda: points.filter_points(scans[next(j) % 10]), args.repeats)
    j = iter(range(10**9))
    cluster_ms = _per_call_ms(lambda: clusters.cluster(kept[next(j) % 10], 0), args.repeats)

    tracker = tracking.Tracker(0.1)
    clock = iter(range(10**9))

    def track_once() -> object:
        k = next(clock)
        return tracker.update(centres[k % 10], 0.1 * k, ego_speed_mps=5.0, azimuth_step_deg=lidar.azimuth_step_deg)

    track_ms = _per_call_ms(track_once, args.repeats)

    tracker2 = tracking.Tracker(0.1)
    clock2 = iter(range(10**9))

    def chain_once() -> object:
        k = next(clock2)
        pts = scans[k % 10]
        found = clusters.cluster(points.filter_points(pts), 0)
        return tracker2.update(found, 0.1 * k, ego_speed_mps=5.0, azimuth_step_deg=lidar.azimuth_step_deg)

    chain_ms = _per_call_ms(chain_once, args.repeats)

    def fmt(ms: tuple[float, float]) -> str:
        return f"{ms[0]:7.2f} ms wall {ms[1]:7.2f} ms CPU"

    print(f"detect_lanes, {cam.width_px}x{cam.height_px} RGB, 5% noise: {fmt(lane_ms)} per frame")
    print(f"lidar, {n_points} points, 4 cars ({np.mean([len(k) for k in kept]):.0f} after filtering), per scan:")
    print(f"  filter_points          {fmt(filter_ms)}")
    print(f"  cluster                {fmt(cluster_ms)}")
    print(f"  Tracker.update         {fmt(track_ms)}")
    print(f"  filter+cluster+track   {fmt(chain_ms)}")
    budget_ms = 10.0
    total_cpu_ms = lane_ms[1] + chain_ms[1]
    print(f"both sensors at 10 Hz: {total_cpu_ms:.2f} ms CPU per simulated 0.1 s")
    print(f"  = {total_cpu_ms / budget_ms:.0%} of the {budget_ms:.0f} ms a 10x-real-time loop has for everything")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
