"""Logic-MDP policies: solve an MDP-ProbLog program into a policy with its Q-table.

    from ego_sim.policy import solve
    policy = solve(Path("rules/driving.pl"))
    policy.action({"free_N": False, "free_NW": True, "free_W": True, "free_SW": True})  # 'overtaking'

:func:`solve` loads and vets the rules file (``program``, ``safety``), grounds
and compiles it once with ProbLog and tabulates next-state marginals and
rewards for every (state, action) (``compiler``), then runs vectorised value
iteration (``value_iteration``). Only this package imports ``problog``, and
only when a program is solved.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from pathlib import Path

from ego_sim.errors import UserError
from ego_sim.policy.model import Policy
from ego_sim.policy.sandbox import Limits

__all__ = ["DEFAULT_EPSILON", "DEFAULT_GAMMA", "Limits", "Policy", "check_executable", "solve"]

DEFAULT_GAMMA = 0.9
"""The paper's discount factor."""

DEFAULT_EPSILON = 1e-9
"""Optimality tolerance [reward units]: far below any Q-value gap of the paper's program."""


def check_parameters(gamma: float, epsilon: float) -> None:
    """Raise UserError unless 0 <= gamma < 1 and epsilon > 0 (both finite)."""
    if not (isinstance(gamma, int | float) and math.isfinite(gamma) and 0.0 <= gamma < 1.0):
        raise UserError(f"the discount gamma must be in [0, 1), got {gamma}", where="--gamma")
    if not (isinstance(epsilon, int | float) and math.isfinite(epsilon) and epsilon > 0.0):
        raise UserError(f"the tolerance epsilon must be a positive number, got {epsilon}", where="--epsilon")


def solve(
    path: Path,
    *,
    gamma: float = DEFAULT_GAMMA,
    epsilon: float = DEFAULT_EPSILON,
    allow_unsafe: bool = False,
    limits: Limits | None = None,
) -> Policy:
    """Solve the MDP-ProbLog program in ``path`` by value iteration.

    Args:
        path: the rules file.
        gamma: discount factor, 0 <= gamma < 1.
        epsilon: the returned policy is epsilon-optimal [reward units]; see
            :mod:`ego_sim.policy.value_iteration` for the stopping rule and the tie-break.
        allow_unsafe: let the program load files and Python modules and use
            ProbLog's I/O built-ins (refused by default, see :mod:`ego_sim.policy.safety`).
        limits: ground, compile and iterate in a child process with this wall time and
            memory (:mod:`ego_sim.policy.sandbox`): for a rules file from a user, where
            it is first solved (``ego-sim policy``, ``run``, a campaign's up-front solve).
            None solves in this process (a campaign's workers, whose parent solved the
            same file under limits before it started them).

    Raises:
        UserError: a bad parameter or a bad rules file, naming file and line, or a
            limit the solve ran into.
    """
    check_parameters(gamma, epsilon)
    path = Path(path)
    # problog is imported here, not when ego_sim.policy is: most commands never need it. Imported
    # before the fork, so that a limited solve's child starts with it.
    from ego_sim.policy import compiler, program  # noqa: F401

    arguments = (path, float(gamma), float(epsilon), allow_unsafe)
    if limits is None:
        return _solve(*arguments)
    from ego_sim.policy.sandbox import run_limited

    return run_limited(_solve, arguments, limits, where=str(path), guard=not allow_unsafe)


def _solve(path: Path, gamma: float, epsilon: float, allow_unsafe: bool) -> Policy:
    from ego_sim.policy.compiler import state_bits, tabulate
    from ego_sim.policy.program import load
    from ego_sim.policy.value_iteration import solve_tabulated

    table = tabulate(load(path, allow_unsafe=allow_unsafe))
    solution = solve_tabulated(table.next_true, table.reward, gamma=gamma, epsilon=epsilon, where=str(path))
    return Policy(
        fluents=table.fluents,
        actions=table.actions,
        gamma=gamma,
        epsilon=epsilon,
        iterations=solution.iterations,
        states=state_bits(len(table.fluents)),
        values=solution.values,
        q=solution.q,
        choice=solution.choice,
    )


def check_executable(actions: Iterable[str], executable: Collection[str], *, where: str | Path) -> None:
    """Refuse a policy whose actions are not all manoeuvres the car executes.

    A rules file may name its actions freely, but a car driven by it can only carry out
    the behaviors ``executable`` lists (today the paper's three, ``ego_sim.control.behavior.BEHAVIORS``);
    an action outside them would be reported as chosen while the car did something else.

    Raises:
        UserError: naming the first unknown action and the executable ones.
    """
    unknown = [a for a in actions if a not in executable]
    if unknown:
        names = ", ".join(unknown)
        raise UserError(
            f"action{'s' if len(unknown) > 1 else ''} {names}: the car executes only {', '.join(executable)}",
            where=where,
            hint="name each action after the behavior it stands for",
        )
