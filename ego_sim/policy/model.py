"""The solved policy: fluents, actions, V and the Q-table that explains each decision (numpy only)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ego_sim.types import FloatArray


@dataclass(frozen=True, eq=False)
class Policy:
    """An optimal policy of an MDP-ProbLog program, with its value function and Q-table.

    State k assigns fluent i the value of bit i of k (``states[k, i]``), so
    the rows of the paper's four-fluent program, with fluents declared in the
    order N, NW, SW, W, come out in the order of its Table 1.

    Attributes:
        fluents: state fluent names, in declaration order.
        actions: action names, in declaration order (ties go to the first).
        gamma: discount factor used.
        epsilon: optimality tolerance used (the policy is epsilon-optimal).
        iterations: Bellman backups value iteration performed.
        states: (2^n, n) bool, True = the fluent holds.
        values: (2^n,) V, the expected discounted reward of acting optimally.
        q: (2^n, m) Q-table, expected discounted reward of each action then acting optimally.
        choice: (2^n,) index into ``actions`` of the chosen action per state.
    """

    fluents: tuple[str, ...]
    actions: tuple[str, ...]
    gamma: float
    epsilon: float
    iterations: int
    states: np.ndarray
    values: FloatArray
    q: FloatArray
    choice: np.ndarray
    _fluent_set: frozenset[str] = field(init=False, repr=False)
    _action_of: tuple[str, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("states", "values", "q", "choice"):
            getattr(self, name).flags.writeable = False
        # What :meth:`action` reads at every decision, twice, as plain Python: the fluents' set and each row's action.
        object.__setattr__(self, "_fluent_set", frozenset(self.fluents))
        object.__setattr__(self, "_action_of", tuple(self.actions[int(c)] for c in self.choice))

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Unpickling (a policy solved in the sandbox's child process) skips __init__: lock the arrays here too.
        self.__dict__.update(state)
        self.__post_init__()

    def index(self, state: Mapping[str, bool]) -> int:
        """Row of ``state`` (a value for every fluent, no other keys)."""
        if state.keys() != self._fluent_set:  # (one set comparison: this runs at every decision, twice)
            missing = [f for f in self.fluents if f not in state]
            unknown = [k for k in state if k not in self.fluents]
            raise ValueError(
                f"a state gives every fluent of {list(self.fluents)} a value"
                + (f"; missing {missing}" if missing else "")
                + (f"; unknown {unknown}" if unknown else "")
            )
        k = 0
        for i, f in enumerate(self.fluents):
            if state[f]:
                k |= 1 << i
        return k

    def action(self, state: Mapping[str, bool]) -> str:
        """The policy's action in ``state``."""
        return self._action_of[self.index(state)]

    def q_values(self, state: Mapping[str, bool]) -> dict[str, float]:
        """Q-value of every action in ``state``, in declaration order."""
        row = self.q[self.index(state)]
        return {a: float(v) for a, v in zip(self.actions, row, strict=True)}

    def value(self, state: Mapping[str, bool]) -> float:
        """V of ``state``, equal to the Q-value of the chosen action."""
        return float(self.values[self.index(state)])

    def rows(self) -> list[dict[str, Any]]:
        """One entry per state: ``{"state": {...}, "action": ..., "value": ..., "q": {...}}``."""
        out: list[dict[str, Any]] = []
        for k in range(self.states.shape[0]):
            out.append(
                {
                    "state": {f: bool(v) for f, v in zip(self.fluents, self.states[k], strict=True)},
                    "action": self.actions[int(self.choice[k])],
                    "value": float(self.values[k]),
                    "q": {a: float(v) for a, v in zip(self.actions, self.q[k], strict=True)},
                }
            )
        return out
