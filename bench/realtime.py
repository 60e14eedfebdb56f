"""Real-time factor of one episode on one core, with a per-stage breakdown.

    python bench/realtime.py [--perception ground_truth|sensors] [--config FTFT] [--band fast] [--repeats 3]
                             [--all-cores]

One core means one: the process (and every thread it starts, Mesa's rasteriser among them) is
pinned to one CPU, and the native libraries run one thread each, as in a campaign's worker
(``worker_env``); ``--all-cores`` lifts both.

Runs the episode ``--repeats`` times in this process and reports the best
run's loop (start-up excluded: SUMO start, MuJoCo compile, policy solve are
printed apart). For the floor it then runs, in the same process, SUMO alone
(step + moving the twin, same cars) and MuJoCo alone (the ego integrating the
same duration), and prints how the whole loop compares with their sum. With sensors it
prints issue 12's targets: the loop's real-time factor, and perception's cost against the
sensing it consumes.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time

from ego_sim.campaign.executors import worker_env

if "--all-cores" not in sys.argv:
    # OpenCV reads its thread count when it loads, Mesa when it makes a context: set before either.
    os.environ.update(worker_env())

from ego_sim import seeding
from ego_sim.episode import run_episode
from ego_sim.paths import DEFAULT_RULES
from ego_sim.scenario import paper_scenario
from ego_sim.spec import BANDS, EpisodeSpec
from ego_sim.traffic import Traffic, ensure_net
from ego_sim.types import Controls
from ego_sim.world import World


def floor(config: str, band: str, duration_s: float, dt_s: float) -> tuple[float, float]:
    """Wall seconds of SUMO alone and of MuJoCo alone for the same episode length."""
    steps = round(duration_s / dt_s)
    with Traffic(ensure_net(), seed=0, step_length_s=dt_s) as traffic:
        sc = paper_scenario(config, BANDS[band], traffic.road, seeding.stream(0, "scenario"))
        traffic.add_ego(sc.ego_start)
        for car in sc.cars:
            traffic.add_car(car.id, lane=car.lane, x_m=car.x_m, speed_mps=car.speed_mps)
        pose = sc.ego_start
        t0 = time.perf_counter()
        for _ in range(steps):
            traffic.step()
            pose = dataclasses.replace(pose, x_m=pose.x_m + pose.speed_mps * dt_s)
            traffic.move_ego(pose)
        sumo_s = time.perf_counter() - t0
        world = World(traffic.road, ego_start=sc.ego_start)
        t0 = time.perf_counter()
        for _ in range(steps):
            world.step(Controls(sc.ego_cruise_mps, 0.0), dt_s)
        mujoco_s = time.perf_counter() - t0
    return sumo_s, mujoco_s


TARGET_SENSORS_RT = 25.0
"""Issue 12: the full-sensor step loop (FTFT fast, one core) at least this many times real time."""
TARGET_PERCEPTION_RATIO = 0.5
"""Issue 12: lane detection plus tracking at most this fraction of render plus ray cast, same run."""


def _verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _loop_s(timings_s: dict[str, float]) -> float:
    """The step loop's wall time: the top-level stages (``perception.*`` are parts of ``perception``)."""
    return sum(v for k, v in timings_s.items() if "." not in k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--perception", default="ground_truth", choices=("ground_truth", "sensors"))
    ap.add_argument("--config", default="FTFT")
    ap.add_argument("--band", default="fast")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--all-cores", action="store_true", help="neither pin to one CPU nor limit library threads")
    args = ap.parse_args()
    if not args.all_cores:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})  # threads started from now on inherit it
        print(f"pinned to CPU {cpu}, one thread per native library (--all-cores to lift)")
    spec = EpisodeSpec(config=args.config, band=args.band, seed=1, perception=args.perception,
                       duration_s=args.duration, rules=DEFAULT_RULES)  # fmt: skip
    best = None
    least_cpu_s = math.inf
    for _ in range(args.repeats):
        cpu0 = time.process_time()
        r = run_episode(spec)
        least_cpu_s = min(least_cpu_s, time.process_time() - cpu0)
        if best is None or _loop_s(r.timings_s) < _loop_s(best.timings_s):
            best = r
    assert best is not None
    loop_s = _loop_s(best.timings_s)
    print(f"episode {args.config} {args.band} {args.perception}: {best.sim_time_s:.1f} s simulated")
    print(f"  whole episode wall {best.wall_time_s:.3f} s  -> {best.sim_time_s / best.wall_time_s:6.1f}x real time")
    # The process's CPU time (Mesa's rasteriser threads included): what a quiet machine's wall time would be.
    print(f"  whole episode CPU  {least_cpu_s:.3f} s  -> {best.sim_time_s / least_cpu_s:6.1f}x real time per CPU-s")
    print(f"  step loop wall     {loop_s:.3f} s  -> {best.sim_time_s / loop_s:6.1f}x real time")
    print(f"  start-up (SUMO start, MuJoCo compile, policy) {best.wall_time_s - loop_s:.3f} s")
    steps = best.sim_time_s / spec.step_length_s
    print(f"  per step ({steps:.0f} steps):")
    for stage, sec in sorted(best.timings_s.items(), key=lambda kv: -kv[1]):
        name = f"  {stage.split('.')[1]} (in perception)" if "." in stage else stage
        print(f"    {name:28} {1e6 * sec / steps:8.1f} us  {100 * sec / loop_s:5.1f} %")
    if args.perception == "sensors":
        rt = best.sim_time_s / loop_s
        verdict = _verdict(rt >= TARGET_SENSORS_RT)
        print(f"  target (issue 12): step loop >= {TARGET_SENSORS_RT:g}x real time: {rt:.1f}x, {verdict}")
        t = best.timings_s
        sensing = t.get("perception.render", 0.0) + t.get("perception.raycast", 0.0)
        perceiving = t.get("perception.lanes", 0.0) + t.get("perception.tracking", 0.0)
        ratio = perceiving / sensing if sensing > 0 else float("nan")
        print(
            f"  target: (lanes + tracking) / (render + raycast) <= {TARGET_PERCEPTION_RATIO:g}: "
            f"{ratio:.2f}, {_verdict(ratio <= TARGET_PERCEPTION_RATIO)}"
        )
    sumo_s, mujoco_s = floor(args.config, args.band, best.sim_time_s, spec.step_length_s)
    total_s = sumo_s + mujoco_s
    print(f"  floor: SUMO alone {sumo_s:.3f} s + MuJoCo alone {mujoco_s:.3f} s = {total_s:.3f} s", end=" ")
    print(f"({best.sim_time_s / total_s:.1f}x real time); whole loop / floor = {loop_s / total_s:.2f}")


if __name__ == "__main__":
    main()
