"""Start-up costs: a worker's imports, a cold episode's set-up, a warm worker's per-episode set-up.

    python bench/startup.py [--perception sensors|ground_truth] [--episodes 4] [--repeats 3]

1. Imports: a fresh interpreter imports what a campaign worker needs to run an episode
   (the worker loop, the episode, SUMO's bridge, the MuJoCo world, the sensors and
   perception), best of ``--repeats`` runs, in wall and CPU seconds; the policy solve's
   own import (ProbLog) is printed apart. Target: under 0.5 s.
2. In one fresh process, ``--episodes`` paper episodes one after another: for each, the
   wall time outside its step loop (``wall_time_s`` minus the timed stages: set-up before
   the first step plus the close after the last). The first pays the policy solve and the
   first GL context; the others are what a warm campaign worker pays per episode. Run twice:
   each episode with a new world and sensors, then keeping them from one episode to the next
   (``ego_sim.episode.Reuse``, what a campaign worker does).
   Target for a warm episode: under 0.2 s before the first step.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

IMPORTS = (
    "ego_sim.campaign.executors",
    "ego_sim.episode",
    "ego_sim.traffic",
    "ego_sim.world",
    "ego_sim.observe_sensors",
    "ego_sim.policy",
)

_IMPORT_CODE = """
import time
c0, w0 = time.process_time(), time.perf_counter()
import {modules}
c1, w1 = time.process_time(), time.perf_counter()
import problog
c2, w2 = time.process_time(), time.perf_counter()
print(w1 - w0, c1 - c0, w2 - w1, c2 - c1)
"""


def imports(repeats: int) -> None:
    code = _IMPORT_CODE.format(modules=", ".join(IMPORTS))
    runs = []
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        runs.append([float(x) for x in out.stdout.split()])
    wall, cpu, pl_wall, pl_cpu = min(runs, key=lambda r: r[0])
    verdict = "met" if wall < 0.5 else "NOT met"
    print(f"worker imports ({', '.join(IMPORTS)}):")
    print(f"  {wall:.3f} s wall, {cpu:.3f} s CPU (best of {repeats}); target < 0.5 s: {verdict}")
    print(f"  + ProbLog for the policy solve: {pl_wall:.3f} s wall, {pl_cpu:.3f} s CPU")
    heavy = [m for m in ("scipy", "sklearn", "filterpy", "pandas") if _imported_by(code, m)]
    print(f"  heavy packages among them: {', '.join(heavy) if heavy else 'none of scipy, sklearn, filterpy, pandas'}")


def _imported_by(code: str, package: str) -> bool:
    probe = code + f"\nimport sys; print('{package}' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return out.stdout.split()[-1] == "True"


def episodes(perception: str, n: int, reuse: bool) -> None:
    from ego_sim.episode import Reuse, run_episode
    from ego_sim.paths import DEFAULT_RULES
    from ego_sim.spec import EpisodeSpec

    configs = ("FTFT", "FFFF", "TFTF", "TTTT")
    kept = Reuse() if reuse else None
    how = "the world and sensors kept (as a campaign worker)" if reuse else "each with a new world and sensors"
    print(f"{n} paper episodes of 20 s in one process, perception {perception}, {how}:")
    warm = []
    for i in range(n):
        spec = EpisodeSpec(
            config=configs[i % len(configs)], band="fast", seed=1 + i, perception=perception, duration_s=20.0,
            rules=DEFAULT_RULES,
        )  # fmt: skip
        t0, c0 = time.perf_counter(), time.process_time()
        r = run_episode(spec, reuse=kept)
        call_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        loop_s = sum(v for k, v in r.timings_s.items() if "." not in k)
        outside_s = call_s - loop_s
        what = "cold (policy solve, first GL context)" if i == 0 else "warm"
        verdict = "" if i == 0 else f"; target < 0.2 s: {'met' if outside_s < 0.2 else 'NOT met'}"
        print(
            f"  episode {i + 1} ({what}): {outside_s:.3f} s outside the step loop, loop {loop_s:.3f} s, "
            f"{call_s:.3f} s wall / {cpu_s:.3f} s CPU in all{verdict}"
        )
        if i:
            warm.append((outside_s, call_s, cpu_s))
    if warm:
        best = min(warm)
        print(
            f"  warm episodes, best: {best[0]:.3f} s outside the loop; {20.0 / best[1]:.0f}x real time wall, "
            f"{20.0 / min(w[2] for w in warm):.0f}x per CPU-second"
        )
    if kept is not None:
        kept.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--perception", default="sensors", choices=("ground_truth", "sensors"))
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    imports(args.repeats)
    episodes(args.perception, args.episodes, reuse=False)
    episodes(args.perception, args.episodes, reuse=True)


if __name__ == "__main__":
    main()
