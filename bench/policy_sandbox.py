"""What the limited child process costs a solve (ego_sim.policy.sandbox).

    python bench/policy_sandbox.py [--runs 30]

Solves the paper's program (rules/driving.pl) in-process and in the limited,
forked child (``solve(..., limits=Limits())``), alternating, and prints the
median and best wall time of each and their difference; then the round trip of
the child alone (fork, limits, audit hook, an empty answer, waitpid). Imports
are done before timing (the first solve), as in ``ego-sim policy``, ``run`` and
a campaign's up-front solve, where the child is used. Campaign workers solve
in-process and pay nothing of this.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

from ego_sim.paths import DEFAULT_RULES as PAPER
from ego_sim.policy import Limits, solve
from ego_sim.policy.sandbox import run_limited


def _time(function: Callable[[], object]) -> float:
    start = time.perf_counter()
    function()
    return (time.perf_counter() - start) * 1000.0


def _nothing() -> None:
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    args = parser.parse_args()
    limits = Limits()
    solve(PAPER)  # imports problog, numpy, PySDD once
    inside: list[float] = []
    child: list[float] = []
    empty: list[float] = []
    for _ in range(args.runs):
        inside.append(_time(lambda: solve(PAPER)))
        child.append(_time(lambda: solve(PAPER, limits=limits)))
        empty.append(_time(lambda: run_limited(_nothing, (), limits, where="-")))
    print(f"rules/driving.pl, {args.runs} runs each [ms]      median    best")
    print(f"  solve in-process                      {statistics.median(inside):8.1f} {min(inside):7.1f}")
    print(f"  solve in the limited child            {statistics.median(child):8.1f} {min(child):7.1f}")
    print(f"  extra cost of the child               {statistics.median(child) - statistics.median(inside):8.1f}")
    print(f"  child round trip alone (empty answer) {statistics.median(empty):8.1f} {min(empty):7.1f}")


if __name__ == "__main__":
    main()
