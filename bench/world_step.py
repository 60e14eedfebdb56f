"""Cost of one co-simulation step of the MuJoCo world: 0.05 s of ego physics plus the mirror of 5 cars.

    python bench/world_step.py [--steps 400] [--dt 0.002 0.005 0.01]

For each physics step it prints microseconds per co-simulation step, split into
mirror, step (physics), ego_pose and ego_contacts, and the real-time factor of
the world alone, as episodes run it: with MuJoCo's stage timers off
(:func:`ego_sim.world.world.stage_timers`). Runs with the timers on, interleaved
with those, give MuJoCo's own split of a physics step (kinematics, collision,
constraint solve) and what the timers cost per physics step. The ego cruises at
10 m/s with a gentle weave; five cars move ahead of it in both lanes.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import mujoco

from ego_sim.types import Controls, EgoPose, RoadGeometry, VehicleState
from ego_sim.world import World
from ego_sim.world.world import stage_timers

ROAD = RoadGeometry("road", 0.0, 2000.0, (-4.8, -1.6), 3.2)
STEP_S = 0.05


def run(dt_s: float, steps: int, *, timers: bool) -> dict[str, float]:
    stage_timers(timers)
    world = World(ROAD, ego_start=EgoPose(20.0, -4.8, 0.0, 10.0, 0.0, 4.5, 1.8), physics_dt_s=dt_s)
    parts = {"mirror": 0.0, "step": 0.0, "ego_pose": 0.0, "ego_contacts": 0.0}
    for k in range(steps + 20):
        if k == 20:  # warm-up done (the pool has grown to the 5 cars: the world's MjData is the one it keeps)
            parts = dict.fromkeys(parts, 0.0)
            d = world._data
            for i in range(len(d.timer)):
                d.timer[i].duration = 0.0
                d.timer[i].number = 0
        t = k * STEP_S
        cars = [
            VehicleState(f"car{i}", 45.0 + 15 * i + 6.0 * t, -4.8 + 3.2 * (i % 2), 0.0, 6.0, 4.5, 1.8, i % 2)
            for i in range(5)
        ]
        t0 = time.perf_counter()
        world.mirror(cars)
        t1 = time.perf_counter()
        world.step(Controls(10.0, 0.01 * math.sin(t)), STEP_S)
        t2 = time.perf_counter()
        world.ego_pose()
        t3 = time.perf_counter()
        world.ego_contacts()
        t4 = time.perf_counter()
        parts["mirror"] += t1 - t0
        parts["step"] += t2 - t1
        parts["ego_pose"] += t3 - t2
        parts["ego_contacts"] += t4 - t3
    out = {k: v / steps * 1e6 for k, v in parts.items()}
    assert d is world._data, "the world recompiled its model after the warm-up"
    n_phys = d.timer[mujoco.mjtTimer.mjTIMER_STEP].number
    for name in ("STEP", "POS_KINEMATICS", "POS_COLLISION", "CONSTRAINT"):
        timer = d.timer[mujoco.mjtTimer.__members__[f"mjTIMER_{name}"].value]
        out[f"mj_{name.lower()}"] = timer.duration / max(n_phys, 1) * 1e6
    out["physics_steps"] = n_phys / steps
    stage_timers(False)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="co-simulation steps of 0.05 s per configuration")
    ap.add_argument("--dt", type=float, nargs="+", default=[0.002, 0.005, 0.01], help="physics steps [s]")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    args = ap.parse_args()
    print(f"{args.steps} co-simulation steps of {STEP_S} s (0.05 s physics + mirror of 5 cars), best of {args.repeats}")
    print(
        f"{'dt [ms]':>8} {'phys/step':>9} {'total us':>9} {'mirror':>7} {'step':>7} {'pose':>6} {'contacts':>8}"
        f" {'us/mj_step':>10} {'kin':>5} {'coll':>5} {'solve':>5} {'timers':>6} {'RTF':>7}"
    )
    for dt in args.dt:
        runs: dict[bool, list[dict[str, float]]] = {False: [], True: []}
        for _ in range(args.repeats):
            for timers in (False, True):
                runs[timers].append(run(dt, args.steps, timers=timers))
        best = min(runs[False], key=lambda r: r["mirror"] + r["step"] + r["ego_pose"] + r["ego_contacts"])
        timed = min(runs[True], key=lambda r: r["step"])
        total = best["mirror"] + best["step"] + best["ego_pose"] + best["ego_contacts"]
        spread = statistics.pstdev([r["step"] for r in runs[False]])
        timers_us = (timed["step"] - best["step"]) / best["physics_steps"]
        print(
            f"{dt * 1e3:8.1f} {best['physics_steps']:9.0f} {total:9.0f} {best['mirror']:7.1f} {best['step']:7.1f}"
            f" {best['ego_pose']:6.1f} {best['ego_contacts']:8.1f} {timed['mj_step']:10.1f}"
            f" {timed['mj_pos_kinematics']:5.1f} {timed['mj_pos_collision']:5.1f} {timed['mj_constraint']:5.1f}"
            f" {timers_us:6.2f} {STEP_S / (total * 1e-6):7.0f}x   (step spread {spread:.0f} us)"
        )
    print("us/mj_step, kin, coll, solve: MuJoCo's stage timers, in runs with them on; timers: their cost per mj_step")


if __name__ == "__main__":
    main()
