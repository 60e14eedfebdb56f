"""How ego_sim.policy scales against mdpproblog 0.3.0 on factored MDP programs.

    python bench/policy_scaling.py [--sizes 4 6 8 10 12] [--epsilon 1e-6] [--timeout 120]

It generates factored programs with n state fluents (each fluent's next value
depends on itself, its neighbour and the action; 3 actions up to n = 6, then
4; an auxiliary crash atom; utilities on fluents, actions and the crash),
solves each with ego_sim and with mdpproblog, each in its own subprocess on
one core (BLAS threads pinned to 1) with mdpproblog given at most --timeout
seconds, and prints n, states, both times, their ratio and the largest value
difference. The first row is the paper's program (rules/driving.pl), end to
end: parse, ground, compile, tabulate and value iteration, best of 5 runs for
both. ego_sim's times are the best of 5 runs (3 for n = 12), mdpproblog's of
one run on generated programs. Times exclude interpreter start and imports. Both solvers run to
the same epsilon (mdpproblog's own stopping rule is 4x looser at equal epsilon).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
PAPER = REPO / "rules" / "driving.pl"


def generate(n: int, m: int, seed: int = 0) -> str:
    """A factored MDP-ProbLog program with n fluents f0..f{n-1} and m actions a0..a{m-1}."""
    rng = random.Random(seed)
    lines = [f"state_fluent(f{i})." for i in range(n)] + [f"action(a{j})." for j in range(m)]
    for i in range(n):
        k = (i + 1) % n
        lines.append(f"{rng.uniform(0.6, 0.95):.3f}::f{i}(1) :- f{i}(0).")
        for j in range(m):
            lines.append(f"{rng.uniform(0.05, 0.6):.3f}::f{i}(1) :- not(f{i}(0)), f{k}(0), a{j}.")
        lines.append(f"utility(f{i}(1), {rng.uniform(-3, 3):.2f}).")
    for j in range(m):
        lines.append(f"utility(a{j}, {rng.uniform(-1.5, 0):.2f}).")
    lines.append(f"0.7::crash(1) :- not(f0(1)), not(f{n - 1}(1)), a0.")
    lines.append("utility(crash(1), -6).")
    return "\n".join(lines) + "\n"


def worker(solver: str, path: Path, epsilon: float, repeat: int) -> dict[str, Any]:
    """Solve ``path`` with one solver; time only the solving (imports done first)."""
    if solver == "ego_sim":
        from ego_sim.policy import solve
        from ego_sim.policy.compiler import tabulate  # noqa: F401  (imports problog before the clock starts)

        best = float("inf")
        for _ in range(repeat):
            start = time.perf_counter()
            policy = solve(path, gamma=0.9, epsilon=epsilon)
            best = min(best, time.perf_counter() - start)
        return {
            "seconds": best,
            "iterations": policy.iterations,
            "fluents": list(policy.fluents),
            "values": policy.values.tolist(),
        }
    from mdpproblog.mdp import MDP
    from mdpproblog.value_iteration import ValueIteration

    text = path.read_text()
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        mdp = MDP(text)
        values, _, iterations = ValueIteration(mdp).run(gamma=0.9, epsilon=epsilon)
        best = min(best, time.perf_counter() - start)
    names = [str(f) for f in mdp.state_fluents()]
    by_state: dict[str, float] = {}
    for state, value in values.items():
        by_state[json.dumps({str(t)[: -len("(0)")]: int(bit) for t, bit in state}, sort_keys=True)] = value
    return {"seconds": best, "iterations": iterations, "fluents": names, "values_by_state": by_state}


def run_worker(solver: str, path: Path, epsilon: float, repeat: int, timeout: float | None) -> dict[str, Any] | None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    command = [sys.executable, __file__, "--worker", solver, str(path), str(epsilon), str(repeat)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=env, check=False)
    except subprocess.TimeoutExpired:
        return None
    if done.returncode != 0:
        raise RuntimeError(f"{solver} failed on {path}:\n{done.stderr}")
    result: dict[str, Any] = json.loads(done.stdout.splitlines()[-1])
    return result


def max_difference(ours: dict[str, Any], theirs: dict[str, Any]) -> float:
    fluents, values, by_state = ours["fluents"], ours["values"], theirs["values_by_state"]
    worst = 0.0
    for k, v in enumerate(values):
        key = json.dumps({f: (k >> i) & 1 for i, f in enumerate(fluents)}, sort_keys=True)
        worst = max(worst, abs(v - by_state[key]))
    return worst


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[4, 6, 8, 10, 12])
    parser.add_argument("--epsilon", type=float, default=1e-6)
    parser.add_argument("--timeout", type=float, default=120.0, help="mdpproblog's limit per program [s]")
    parser.add_argument("--worker", nargs=4, metavar=("SOLVER", "PATH", "EPSILON", "REPEAT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        solver, path, epsilon, repeat = args.worker
        print(json.dumps(worker(solver, Path(path), float(epsilon), int(repeat))))
        return 0

    print(f"gamma = 0.9, epsilon = {args.epsilon:g}, mdpproblog timeout {args.timeout:g} s, one core per solver")
    header = f"{'program':>10} {'n':>3} {'m':>2} {'states':>6} {'ego_sim s':>10} {'mdpproblog s':>13} {'ratio':>8}"
    print(header + f" {'max |dV|':>9}")
    with tempfile.TemporaryDirectory() as folder:
        jobs: list[tuple[str, int, int, Path, int]] = [("paper", 4, 3, PAPER, 5)]
        for n in args.sizes:
            m = 3 if n <= 6 else 4
            path = Path(folder) / f"factored_{n}.pl"
            path.write_text(generate(n, m))
            jobs.append(("generated", n, m, path, 5 if n <= 10 else 3))
        for label, n, m, path, repeat in jobs:
            ours = run_worker("ego_sim", path, args.epsilon, repeat, None)
            if ours is None:
                raise RuntimeError("ego_sim timed out")
            theirs = run_worker("mdpproblog", path, args.epsilon, 5 if label == "paper" else 1, args.timeout)
            ours_s = float(ours["seconds"])
            if theirs is None:
                theirs_text, ratio_text, diff_text = f"> {args.timeout:g}", f"> {args.timeout / ours_s:.0f}x", "-"
            else:
                theirs_s = float(theirs["seconds"])
                theirs_text, ratio_text = f"{theirs_s:.3f}", f"{theirs_s / ours_s:.0f}x"
                diff_text = f"{max_difference(ours, theirs):.1e}"
            print(
                f"{label:>10} {n:>3} {m:>2} {2**n:>6} {ours_s:>10.3f} {theirs_text:>13} {ratio_text:>8} {diff_text:>9}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
