"""Campaign throughput: episodes per minute on 1 and on 2 local workers, and the full paper campaign.

    python bench/campaign_scaling.py                  # 32 paper episodes on 1 then 2 workers, sensors and ground truth
    python bench/campaign_scaling.py --duration 8     # the same with shorter episodes
    python bench/campaign_scaling.py --perception ground_truth   # (or sensors) only one of them
    python bench/campaign_scaling.py --paper          # campaigns/paper.toml on 2 workers (320 episodes)
    python bench/campaign_scaling.py --paper --sample 16   # 16 of its episodes (every 20th), extrapolated
    python bench/campaign_scaling.py --repeats 1      # one run of the small spec per worker count (default 3)

The small spec is one repetition of every configuration in both bands, each episode as long as
the paper campaign's (``duration_s`` of campaigns/paper.toml): the episodes users run. The workers'
start-up is paid once per campaign: the fork server imports libsumo, MuJoCo and numpy (about
0.4 s on one core, while the other waits: 0.15 s of it is loading libsumo and the 135 shared
libraries it links, and with PYTHONDONTWRITEBYTECODE set ego_sim is compiled each time) and forks
the workers, so the first episode starts about 0.4 s in; it weighs less the longer the campaign,
and with ground truth it is about a quarter of the 2-worker run. Each run goes into a fresh
temporary folder.

Besides the wall time it prints where the time went: the episodes' own per-stage timings
(``timings_s`` in episodes.csv, summed over episodes) and the rest (worker start-up, imports,
SUMO start and close, the runner; local workers get the campaign's solved policy, they do not solve it).
Targets: >= 1.8x from 1 to 2 workers on 2 cores; on 2 workers, per worker, start-up and
report included, >= 20x real time with sensors and >= 200x with ground truth (issue 12);
the paper campaign under 3 minutes. The small spec runs ``--repeats`` times per worker count and
the verdict is the best run's (what ``timeit`` does: on a shared machine other tenants only ever
slow a run down); the median is printed beside it.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import ego_sim
from ego_sim.campaign.csvfile import read_episodes_csv
from ego_sim.campaign.executors import LocalExecutor
from ego_sim.campaign.runner import run_campaign, run_episodes
from ego_sim.campaign.spec import expand, load_spec
from ego_sim.paths import CAMPAIGNS_DIR, DEFAULT_RULES

SMALL = """
name = "scaling"
kind = "paper"
rules = "{rules}"
perception = "{perception}"
duration_s = {duration}
seed = 3
repetitions = 1
configs = "all"
bands = ["slow", "fast"]
"""


TARGET_PER_WORKER = {"sensors": 20.0, "ground_truth": 200.0}
"""Issue 12: simulated seconds per wall second per worker, on 2 workers, start-up and report included."""


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_run(spec_path: Path, workers: int, sample: int = 0) -> tuple[float, float, list[dict[str, str]]]:
    """Run the spec; return its wall time [s], its workers' CPU time [s] and its episode rows."""
    spec = load_spec(spec_path)
    with tempfile.TemporaryDirectory(prefix="ego-bench-") as tmp:
        cpu0, parent0 = _children_cpu_s(), time.process_time()
        start = time.perf_counter()
        if sample:
            episodes = expand(spec)
            picked = episodes[:: max(1, len(episodes) // sample)][:sample]
            stats = run_episodes(picked, Path(tmp), LocalExecutor(workers=workers), progress=sys.stderr)
            failed = stats.failed
        else:
            failed = run_campaign(spec, Path(tmp), LocalExecutor(workers=workers), progress=sys.stderr).stats.failed
        wall_s = time.perf_counter() - start
        cpu_s = _children_cpu_s() - cpu0  # the worker processes, reaped when the pool closed
        parent_s = time.process_time() - parent0  # this process: the runner, the store, the report
        rows = read_episodes_csv(Path(tmp) / "episodes.csv")
    print(
        f"  workers used {cpu_s:.1f} CPU-s in {wall_s:.1f} s on {workers} worker(s): "
        f"{100 * cpu_s / (wall_s * workers):.0f}% of the cores they could have had "
        f"(less means other processes on the machine took the rest); {cpu_s / max(len(rows), 1):.3f} CPU-s per episode"
    )
    print(f"  the runner (this process: solve, store, report) used {parent_s:.2f} CPU-s")
    if failed:
        bad = [r for r in rows if r["status"] != "ok"]
        print(f"  warning: {len(bad)} episodes failed, e.g. {bad[0]['error']}")
    return wall_s, cpu_s, rows


def breakdown(wall_s: float, workers: int, rows: list[dict[str, str]]) -> str:
    stages: dict[str, float] = defaultdict(float)
    for r in rows:
        for item in filter(None, r.get("timings_s", "").split(";")):
            name, value = item.split("=")
            stages[name] += float(value)
    episode_s = sum(float(r["wall_time_s"] or 0) for r in rows)
    sim_s = sum(float(r["sim_time_s"] or 0) for r in rows)
    capacity_s = wall_s * workers
    lines = [
        f"  worker-seconds available {capacity_s:.1f} s; inside run_episode {episode_s:.1f} s "
        f"({100 * episode_s / capacity_s:.0f}%); outside (start-up, imports, runner, idle) "
        f"{capacity_s - episode_s:.1f} s",
        f"  simulated {sim_s:.0f} s in {episode_s:.1f} s of episode wall time: "
        f"{sim_s / max(episode_s, 1e-9):.1f}x real time",
    ]
    # A dotted stage ("perception.render") is a part of its parent ("perception").
    top = {k: v for k, v in stages.items() if "." not in k}
    for name, seconds in sorted(top.items(), key=lambda kv: -kv[1]):
        lines.append(f"    {name:<22} {seconds:8.1f} s  {100 * seconds / max(episode_s, 1e-9):5.1f}% of episode time")
        parts = {k: v for k, v in stages.items() if k.startswith(name + ".")}
        for part, part_s in sorted(parts.items(), key=lambda kv: -kv[1]):
            lines.append(f"      {part:<20} {part_s:8.1f} s  {100 * part_s / max(episode_s, 1e-9):5.1f}%")
    rest = episode_s - sum(top.values())
    lines.append(
        f"    {'(untimed)':<12} {rest:8.1f} s  {100 * rest / max(episode_s, 1e-9):5.1f}% (set-up, SUMO start, ...)"
    )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paper", action="store_true", help="time campaigns/paper.toml on 2 workers")
    parser.add_argument("--sample", type=int, default=0, help="with --paper: run only this many of its episodes")
    parser.add_argument("--perception", choices=("sensors", "ground_truth", "both"), default="both")
    parser.add_argument("--duration", type=float, default=None, help="episode duration of the small spec [s]")
    parser.add_argument(
        "--repeats", type=int, default=3, help="runs of the small spec per worker count; the best one's is the verdict"
    )
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    if args.duration is None:
        args.duration = load_spec(CAMPAIGNS_DIR / "paper.toml").template.duration_s
    print(f"cores: {os.cpu_count()}")
    episode_py = Path(ego_sim.__file__).with_name("episode.py")
    if sys.dont_write_bytecode and not Path(importlib.util.cache_from_source(str(episode_py))).exists():
        print(
            "note: PYTHONDONTWRITEBYTECODE is set and ego_sim has no bytecode, so the fork server compiles "
            "ego_sim's modules at every campaign's start (about 65 ms of its 0.4 s here); where Python writes "
            "bytecode (its default) it does so once. `python -m compileall -q ego_sim` writes it here."
        )
    if args.paper:
        spec = CAMPAIGNS_DIR / "paper.toml"
        total = load_spec(spec).n_episodes
        wall_s, _, rows = timed_run(spec, 2, args.sample)
        what = f"{len(rows)} of its {total} episodes" if args.sample else f"{len(rows)} episodes"
        print(
            f"paper campaign, 2 workers: {what} in {wall_s:.1f} s = {wall_s / 60:.2f} min "
            f"({len(rows) / wall_s * 60:.1f} episodes/min)"
        )
        full_s = wall_s / len(rows) * total
        if args.sample:
            print(f"  extrapolated to all {total}: {full_s / 60:.1f} min at this rate")
        sim_s = sum(float(r["sim_time_s"] or 0) for r in rows)
        print(f"  {sim_s / (wall_s * 2):.1f}x real time per worker, start-up included")
        verdict = "met" if full_s < 180 else "NOT met"
        print(f"  target (issue 12): the paper campaign under 3 min on 2 workers: {full_s / 60:.2f} min, {verdict}")
        print(breakdown(wall_s, 2, rows))
        return 0
    verdicts = []
    for perception in ("sensors", "ground_truth") if args.perception == "both" else (args.perception,):
        verdicts.append(small_spec(perception, args.duration, args.repeats))
    print("issue 12's targets, per worker on 2 workers, start-up and report included:")
    for line in verdicts:
        print(f"  {line}")
    return 0


def small_spec(perception: str, duration_s: float, repeats: int) -> str:
    """Run the small spec ``repeats`` times on 1 then 2 workers; return the verdict line of the 2-worker
    throughput (its best run's, as ``timeit`` takes the best: on a shared machine the others' share
    of the cores only ever slows a run down)."""
    with tempfile.TemporaryDirectory(prefix="ego-bench-spec-") as tmp:
        spec = Path(tmp) / "scaling.toml"
        spec.write_text(SMALL.format(rules=DEFAULT_RULES, perception=perception, duration=duration_s))
        n = load_spec(spec).n_episodes
        print(f"small spec: {n} episodes of {duration_s:g} s, perception {perception}")
        rates: dict[int, float] = {}
        per_worker: list[float] = []
        for workers in (1, 2):
            runs = []
            for _ in range(repeats):
                wall_s, cpu_s, rows = timed_run(spec, workers)
                sim_s = sum(float(r["sim_time_s"] or 0) for r in rows)
                runs.append((wall_s, rows))
                per_worker.append(sim_s / (wall_s * workers))
                print(
                    f"{workers} worker(s): {len(rows)} episodes in {wall_s:.2f} s = {len(rows) / wall_s * 60:.1f} "
                    f"episodes/min; {per_worker[-1]:.1f}x real time per worker (simulated s per wall s per worker, "
                    f"start-up included); {sim_s / max(cpu_s, 1e-9):.1f}x per CPU-second of the workers "
                    "(what a quiet machine gives)"
                )
            wall_s, rows = min(runs, key=lambda run: run[0])
            rates[workers] = len(rows) / wall_s * 60
            if repeats > 1:
                print(
                    f"{workers} worker(s), best of {repeats}: {wall_s:.2f} s, {max(per_worker[-repeats:]):.1f}x real "
                    f"time per worker (median {statistics.median(run[0] for run in runs):.2f} s, "
                    f"{statistics.median(per_worker[-repeats:]):.1f}x); the best run's breakdown:"
                )
            print(breakdown(wall_s, workers, rows))
    print(f"speed-up 1 -> 2 workers: {rates[2] / rates[1]:.2f}x (best runs; target >= 1.8x)")
    target = TARGET_PER_WORKER[perception]
    best = max(per_worker[-repeats:])
    what = f"best of {repeats}, median {statistics.median(per_worker[-repeats:]):.1f}x" if repeats > 1 else "one run"
    return f"{perception}: {best:.1f}x real time per worker ({what}; target >= {target:g}x): " + (
        "met" if best >= target else "NOT met"
    )


if __name__ == "__main__":
    raise SystemExit(main())
