"""Cost of one co-simulation step on SUMO's side: ``Traffic.move_ego()`` + ``Traffic.step()``.

Prints the mean wall time per step [us] (and the real-time factor it alone
would allow at the step length) for:

* the paper's scenarios: the ego twin and 5 scenario cars that keep their lanes;
* what-if traffic: the ego twin in flows at 30 veh/km/lane on both lanes, with
  every vehicle returned, and with ``view_range_m=100`` (only those near the twin);
* the same without the Python side (bare ``simulationStep``), to show SUMO's floor.

Usage: python bench/sumo_step.py [--steps N] [--density D]
"""

from __future__ import annotations

import argparse
import time

from ego_sim.seeding import stream
from ego_sim.traffic.net import ensure_net
from ego_sim.traffic.sim import Traffic
from ego_sim.types import EgoPose

DT_S = 0.05
EGO_SPEED_MPS = 8.0


def _ego(x_m: float, y_m: float, speed_mps: float) -> EgoPose:
    return EgoPose(x_m, y_m, 0.0, speed_mps, 0.0, 4.5, 1.8)


def run(kind: str, steps: int, density: float, view_range_m: float | None = None) -> tuple[float, float, int, float]:
    """(mean and best-tenth mean us per move_ego + step, vehicles at the end, mean us of SUMO's step alone)."""
    import libsumo

    with Traffic(ensure_net(), seed=1, step_length_s=DT_S, view_range_m=view_range_m) as traffic:
        road = traffic.road
        y0 = road.lane_center_y_m[0]
        x = 200.0
        # the twin moves blindly (no driver): at the scenario cars' speed, or the flows' slowest
        speed = EGO_SPEED_MPS if kind == "scenario" else 5.0
        traffic.add_ego(_ego(x, y0, speed))
        if kind == "scenario":
            # the paper's regions around the ego: N, NW, W, SW and one car far ahead
            for vid, lane, dx in (("N", 0, 18.0), ("NW", 1, 18.0), ("W", 1, 0.0), ("SW", 1, -13.0), ("far", 0, 60.0)):
                traffic.add_car(vid, lane=lane, x_m=x + dx, speed_mps=EGO_SPEED_MPS)
        else:
            traffic.add_flows(density, (5.0, 10.0), stream(1, "traffic"))
        states = traffic.step()
        blocks = 10
        block_s = []
        for _ in range(blocks):
            t0 = time.perf_counter()
            for _ in range(steps // blocks):
                x += speed * DT_S
                traffic.move_ego(_ego(x, y0, speed))
                states = traffic.step()
            block_s.append(time.perf_counter() - t0)
        n = blocks * (steps // blocks)
        # SUMO's floor: the same simulation stepped further with no Python work around the step.
        t1 = time.perf_counter()
        for _ in range(n):
            libsumo.simulationStep()
        sumo_s = time.perf_counter() - t1
        per_block = steps // blocks
        return sum(block_s) / n * 1e6, min(block_s) / per_block * 1e6, len(states), sumo_s / n * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--steps", type=int, default=1000, help="steps timed per case (default 1000)")
    parser.add_argument("--density", type=float, default=30.0, help="flow density [veh/km/lane] (default 30)")
    args = parser.parse_args()
    print(f"step length {DT_S} s; budget for the whole co-simulation at 100x real time: {DT_S / 100 * 1e6:.0f} us")
    print("us/step: mean over all steps; best: mean of the fastest tenth of the run (less noise from a busy machine)")
    print(f"{'case':<36}{'vehicles':>9}{'us/step':>10}{'best':>8}{'bare SUMO us':>14}{'x real time':>13}")
    cases = (
        ("scenario", "paper scenario, 5 cars", None),
        ("flows", f"flows {args.density:g} veh/km/lane", None),
        ("flows", f"flows {args.density:g}, view range 100 m", 100.0),
    )
    for kind, label, view_range_m in cases:
        us, best, n, bare = run(kind, args.steps, args.density, view_range_m)
        print(f"{label:<36}{n:>9}{us:>10.0f}{best:>8.0f}{bare:>14.0f}{DT_S * 1e6 / us:>13.0f}")


if __name__ == "__main__":
    main()
