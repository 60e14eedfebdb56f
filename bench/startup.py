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


# What an episode does outside its step loop, each timed by wrapping it (in this process only).
SET_UP_PARTS = (
    ("ego_sim.episode", None, "check_spec", "spec check"),
    ("ego_sim.episode", None, "rulebook_of", "policy lookup (solve when cold)"),
    ("ego_sim.traffic", None, "ensure_net", "net up to date"),
    ("ego_sim.traffic.sim", "Traffic", "__init__", "SUMO start (libsumo.start: net, vtypes)"),
    ("ego_sim.episode", "_Episode", "_populate", "scene: ego twin and cars into SUMO"),
    ("ego_sim.world.world", "World", "__init__", "World build (scene XML, compile)"),
    ("ego_sim.world.world", "World", "reset", "World reset"),
    ("ego_sim.observe_sensors", "SensorObserver", "__init__", "sensors new (camera GL context)"),
    ("ego_sim.observe_sensors", "SensorObserver", "restart", "sensors restart"),
    ("ego_sim.record", "Recorder", "__init__", "Recorder"),
    ("ego_sim.observe_sensors", "SensorObserver", "close", "sensors close (GL context)"),
    ("ego_sim.record", "Recorder", "finish", "Recorder finish (trace, scores)"),
    ("ego_sim.traffic.sim", "Traffic", "close", "SUMO close (writes SSM, read back)"),
)


class _Parts:
    """Wall and CPU time spent in each of ``SET_UP_PARTS`` since the last :meth:`take`."""

    def __init__(self) -> None:
        import importlib

        self.seconds: dict[str, list[float]] = {}
        for module, owner, name, label in SET_UP_PARTS:
            target = importlib.import_module(module)
            holder = getattr(target, owner) if owner else target
            setattr(holder, name, self._timed(getattr(holder, name), label))

    def _timed(self, fn: object, label: str) -> object:
        def timed(*args: object, **kwargs: object) -> object:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)  # type: ignore[operator]
            finally:
                spent = self.seconds.setdefault(label, [0.0, 0.0])
                spent[0] += time.perf_counter() - t0
                spent[1] += time.process_time() - c0

        return timed

    def take(self) -> dict[str, list[float]]:
        out, self.seconds = self.seconds, {}
        return out


def episodes(perception: str, n: int, reuse: bool, parts: _Parts) -> None:
    from ego_sim.episode import Reuse, run_episode
    from ego_sim.paths import DEFAULT_RULES
    from ego_sim.spec import EpisodeSpec

    configs = ("FTFT", "FFFF", "TFTF", "TTTT")
    kept = Reuse() if reuse else None
    how = "the world and sensors kept (as a campaign worker)" if reuse else "each with a new world and sensors"
    print(f"{n} paper episodes of 20 s in one process, perception {perception}, {how}:")
    warm = []
    warm_parts: dict[str, list[float]] = {}
    parts.take()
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
            for label, (wall_s, part_cpu_s) in parts.take().items():
                spent = warm_parts.setdefault(label, [0.0, 0.0])
                spent[0] += wall_s
                spent[1] += part_cpu_s
        else:
            parts.take()
    if warm:
        print(
            f"  warm episodes, best: {min(w[0] for w in warm):.3f} s outside the loop; "
            f"{20.0 / min(w[1] for w in warm):.0f}x real time wall, "
            f"{20.0 / min(w[2] for w in warm):.0f}x per CPU-second; "
            f"mean {20.0 * len(warm) / sum(w[1] for w in warm):.0f}x wall, "
            f"{20.0 * len(warm) / sum(w[2] for w in warm):.0f}x per CPU-second"
        )
        print("  where a warm episode's time outside the loop goes (mean per episode, wall / CPU):")
        for label, (wall_s, part_cpu_s) in warm_parts.items():
            print(f"    {label:<42} {1000 * wall_s / len(warm):6.2f} ms / {1000 * part_cpu_s / len(warm):6.2f} ms")
    if kept is not None:
        kept.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--perception", default="sensors", choices=("ground_truth", "sensors"))
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    imports(args.repeats)
    parts = _Parts()
    episodes(args.perception, args.episodes, reuse=False, parts=parts)
    episodes(args.perception, args.episodes, reuse=True, parts=parts)


if __name__ == "__main__":
    main()
