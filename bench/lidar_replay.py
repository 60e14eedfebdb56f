"""Lidar perception cost per scan on the scans of a real sensors episode, stage by stage.

    python bench/lidar_replay.py [--config FTFT] [--band fast] [--seed 1] [--repeats 15]

Runs one episode with sensors (SUMO + MuJoCo, the lidar's own ray cast), keeps every scan the
observer hands to the perception with the ego's odometry, then replays them ``--repeats`` times
through filter -> cluster -> track in this process and prints the best replay's time per scan of
each stage, in CPU time (steadier than wall time on a shared machine) and wall time. The
replay's tracks are checked against the episode's own. ``bench/realtime.py`` times the same
stages inside the episode loop (its ``tracking`` is all three).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from ego_sim import observe_sensors
from ego_sim.episode import run_episode
from ego_sim.paths import DEFAULT_RULES
from ego_sim.perception import clusters, occupancy, points, tracking
from ego_sim.spec import EpisodeSpec
from ego_sim.types import Track

Scan = tuple[np.ndarray, float, int, dict[str, Any], list[Track]]


def record_scans(spec: EpisodeSpec) -> list[Scan]:
    """Every (points, time, seed, keyword arguments, tracks) the episode's perception saw."""
    scans: list[Scan] = []
    original = observe_sensors.perceive_vehicles

    def recording(points_m: Any, tracker: tracking.Tracker, time_s: float, seed: Any, **kw: Any) -> list[Track]:
        tracks = original(points_m, tracker, time_s, seed, **kw)
        scans.append((np.array(points_m, copy=True), time_s, seed, kw, tracks))
        return tracks

    observe_sensors.perceive_vehicles = recording  # type: ignore[assignment]
    try:
        run_episode(spec)
    finally:
        observe_sensors.perceive_vehicles = original
    return scans


def replay(scans: list[Scan], clock: Any) -> tuple[list[list[Track]], list[float]]:
    """The tracks of each scan and the seconds spent in filter, cluster, track (by ``clock``)."""
    tracker = tracking.Tracker(0.1)
    spent = [0.0, 0.0, 0.0]
    out = []
    for pts, time_s, seed, kw, _ in scans:
        t0 = clock()
        kept = points.filter_points(pts)
        t1 = clock()
        centres = clusters.cluster(
            kept,
            seed,
            car_length_m=kw["car_length_m"],
            car_width_m=kw["car_width_m"],
            azimuth_step_deg=kw["azimuth_step_deg"],
        )
        t2 = clock()
        speed, yaw_rate = kw["ego_speed_mps"], kw["ego_yaw_rate_radps"]
        step = kw["azimuth_step_deg"]
        out.append(
            tracker.update(centres, time_s, ego_speed_mps=speed, ego_yaw_rate_radps=yaw_rate, azimuth_step_deg=step)
        )
        t3 = clock()
        spent[0] += t1 - t0
        spent[1] += t2 - t1
        spent[2] += t3 - t2
    return out, spent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--config", default="FTFT")
    ap.add_argument("--band", default="fast")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args(argv)
    spec = EpisodeSpec(config=args.config, band=args.band, seed=args.seed, perception="sensors",
                       duration_s=20.0, rules=DEFAULT_RULES)  # fmt: skip
    scans = record_scans(spec)
    n = len(scans)
    # The replay goes through perceive_vehicles' own steps: it must give the episode's tracks.
    tracker = tracking.Tracker(0.1)
    same = all(occupancy.perceive_vehicles(p, tracker, t, s, **kw) == tr for p, t, s, kw, tr in scans)
    kept = [len(points.filter_points(s[0])) for s in scans]
    size = np.mean([len(s[0]) for s in scans])
    print(f"episode {args.config} {args.band} seed {args.seed}: {n} scans of {size:.0f} points")
    print(f"  ({np.median(kept):.0f} median off the ground); the replay gives the episode's tracks: {same}")
    for name, clock in (("CPU", time.process_time), ("wall", time.perf_counter)):
        best = [float("inf")] * 3
        for _ in range(args.repeats):
            spent = replay(scans, clock)[1]
            best = [min(b, s) for b, s in zip(best, spent, strict=True)]
        per = [b / n * 1e6 for b in best]
        print(f"  best of {args.repeats}, {name:4s} us a scan: filter {per[0]:6.1f}  cluster {per[1]:6.1f}", end="")
        print(f"  track {per[2]:6.1f}  all {sum(per):6.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
