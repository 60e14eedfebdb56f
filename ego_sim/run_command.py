"""``ego-sim run``: play one of the paper's scenarios and print its summary."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import sandbox
from ego_sim.scenario import CONFIG_REGIONS
from ego_sim.spec import EpisodeResult, EpisodeSpec, check_band, check_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="scenario: four letters T/F for N, NW, SW, W (e.g. FTFT)")
    parser.add_argument("--band", default="slow", help="other cars' speed band: slow [3.5, 5] m/s or fast [5, 10] m/s")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (SUMO --seed and every random draw)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    parser.add_argument("--rules", type=Path, default=DEFAULT_RULES, help="MDP-ProbLog program for the policy")
    parser.add_argument(
        "--perception", choices=("sensors", "ground_truth"), default="sensors",
        help="where the ego's knowledge comes from (default: its camera and lidar)",
    )  # fmt: skip
    parser.add_argument("--step-length", type=float, default=0.05, help="SUMO and co-simulation step [s]")
    parser.add_argument("--decision-hz", type=float, default=10.0, help="how often the policy is consulted [Hz]")
    parser.add_argument("--trace", type=Path, help="write one CSV row per step here")
    parser.add_argument("--sumo-output", type=Path, help="write SUMO's FCD and collision output and a replay .sumocfg")
    parser.add_argument("--video", type=Path, help="write the camera beside a top-down view to this .mp4")
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object instead of the summary")
    sandbox.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    from ego_sim.episode import run_episode

    spec = EpisodeSpec(
        kind="paper",
        seed=args.seed,
        config=check_config(args.config),
        band=check_band(args.band),
        duration_s=args.duration,
        rules=args.rules,
        perception=args.perception,
        step_length_s=args.step_length,
        decision_hz=args.decision_hz,
        trace_path=args.trace,
        sumo_output_dir=args.sumo_output,
        video_path=args.video,
    )
    result = run_episode(spec, limits=sandbox.from_args(args))
    print(json.dumps(summary_json(result)) if args.json else summary_text(result))
    return 0 if not result.end_reason.startswith("error") else 1


def summary_json(r: EpisodeResult) -> dict[str, object]:
    """The documented JSON shape of ``ego-sim run --json``."""
    return {
        "config": r.config,
        "band": r.band,
        "seed": r.seed,
        "perception": r.perception,
        "ideal_action": r.ideal_action,
        "chosen_action": r.chosen_action,
        "correct": r.correct,
        "crash": r.crash,
        "crash_time": r.crash_time_s,
        "crash_other": r.crash_other or None,
        "end_reason": r.end_reason,
        "sim_time": r.sim_time_s,
        "wall_time": round(r.wall_time_s, 3),
        "distance_m": round(r.distance_m, 3),
        "overtakes_started": r.overtakes_started,
        "overtakes_completed": r.overtakes_completed,
        "occupancy_accuracy": r.occupancy_accuracy,
        "occupancy_accuracy_by_region": (
            None if r.occupancy_accuracy is None else {k: getattr(r, f"occupancy_accuracy_{k}") for k in CONFIG_REGIONS}
        ),
        "velocity_rmse_mps": r.velocity_rmse_mps,
        "lane_offset_rms_m": r.lane_offset_rms_m,
        "min_ttc_s": r.min_ttc_s,
        "timeline": [[t, b] for t, b in r.timeline],
    }


def summary_text(r: EpisodeResult) -> str:
    crash = "none" if r.crash is None else f"{r.crash} at {r.crash_time_s:.2f} s with {r.crash_other}"
    rtf = r.sim_time_s / r.wall_time_s if r.wall_time_s > 0 else math.inf
    lines = [
        f"scenario       {r.config} ({r.band} band, seed {r.seed}, {r.perception})",
        f"ideal action   {r.ideal_action}",
        f"chosen action  {r.chosen_action or '(no decision)'}  [{'correct' if r.correct else 'WRONG'}]",
        f"crash          {crash}",
        f"ended by       {r.end_reason}",
        f"distance       {r.distance_m:.1f} m",
        "behaviors      " + " -> ".join(f"{b}@{t:.1f}s" for t, b in r.timeline),
        f"time           {r.sim_time_s:.2f} s simulated in {r.wall_time_s:.2f} s wall ({rtf:.0f}x real time)",
    ]
    return "\n".join(lines)
