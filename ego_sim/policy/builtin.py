"""Built-in comparison policies that need no rules file: one action whatever the state."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from ego_sim.types import Occupancy


@dataclass(frozen=True, slots=True)
class ConstantPolicy:
    """Answers ``answer`` in every state; ``fluents`` and ``actions`` as a solved :class:`Policy` has them."""

    name: str
    answer: str
    actions: Sequence[str] = ("keep_distance", "overtaking", "steady_motion")

    @property
    def fluents(self) -> list[str]:
        return list(Occupancy().fluents())

    def action(self, fluents: Mapping[str, bool]) -> str:
        return self.answer


CONSTANT = {"always_keep_distance": "keep_distance", "always_steady": "steady_motion"}
"""The constant built-ins by name: their one action."""


def constant(name: str) -> ConstantPolicy:
    return ConstantPolicy(name, CONSTANT[name])
