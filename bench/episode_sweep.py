"""Run every paper scenario in both bands over several seeds and print the counts.

    python bench/episode_sweep.py [--perception ground_truth|sensors] [--seeds 5] [--duration 20]

Prints, per band, how many episodes chose Table 1's action, how many crashed
(by type), and, for sensors, the perception figures against ground truth
(occupancy accuracy at the decisions, overall and per region; RMS velocity
error of tracks at least 1 s old; RMS lateral offset on straight driving),
then every episode that was wrong or crashed. Episodes run one after another in this process.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import time

from ego_sim.episode import run_episode
from ego_sim.paths import DEFAULT_RULES
from ego_sim.spec import ALL_CONFIGS, BANDS, EpisodeSpec
from ego_sim.types import CONFIG_REGIONS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--perception", default="ground_truth", choices=("ground_truth", "sensors"))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    bad = []
    print(f"perception={args.perception} seeds={args.seeds} duration={args.duration} s")
    print(f"{'band':5} {'episodes':>8} {'correct':>8} {'crashes':>8}  crash types       occ.acc  vel.rmse  lane.rms")
    for band in BANDS:
        n = correct = 0
        crashes: collections.Counter[str] = collections.Counter()
        occ, vel, lane = [], [], []
        by_region: dict[str, list[float]] = {region: [] for region in CONFIG_REGIONS}
        started = completed = 0
        end_offsets: list[float] = []
        for config in ALL_CONFIGS:
            for seed in range(args.seeds):
                spec = EpisodeSpec(config=config, band=band, seed=seed, perception=args.perception,
                                   duration_s=args.duration, rules=DEFAULT_RULES)  # fmt: skip
                r = run_episode(spec)
                n += 1
                correct += r.correct
                started += r.overtakes_started
                completed += r.overtakes_completed
                if r.overtakes_completed and r.end_lane == 0:
                    end_offsets.append(abs(r.end_offset_m))
                if r.crash:
                    crashes[r.crash] += 1
                for acc, value in (
                    (occ, r.occupancy_accuracy),
                    (vel, r.velocity_rmse_mps),
                    (lane, r.lane_offset_rms_m),
                ):
                    if value is not None:
                        acc.append(value)
                for region in CONFIG_REGIONS:
                    value = getattr(r, f"occupancy_accuracy_{region}")
                    if value is not None:
                        by_region[region].append(value)
                if not r.correct or r.crash or r.end_reason not in ("duration", "end_of_road"):
                    bad.append(
                        (config, band, seed, r.ideal_action, r.chosen_action, r.crash, r.crash_time_s, r.end_reason)
                    )

        def fmt(xs: list[float]) -> str:
            return f"{statistics.fmean(xs):.4f}" if xs else "-"

        types = ",".join(f"{k}:{v}" for k, v in sorted(crashes.items())) or "-"
        print(
            f"{band:5} {n:8d} {correct:8d} {sum(crashes.values()):8d}  {types:16}",
            f"{fmt(occ):>8} {fmt(vel):>9} {fmt(lane):>9}",
        )
        if occ:
            print("      occupancy accuracy per region:", ", ".join(f"{k} {fmt(v)}" for k, v in by_region.items()))
        worst = max(end_offsets, default=float("nan"))
        print(f"      overtakes started {started}, completed {completed}; after them, ended in the right lane")
        print(f"      {len(end_offsets)} times, worst |offset from its centre| {worst:.3f} m")
    for b in bad:
        print("  not clean:", *b)
    print(f"wall time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
