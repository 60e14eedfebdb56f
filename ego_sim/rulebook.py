"""The models that drive an episode: one rules file for every lane, or one per lane, each with its vocabulary.

    --rules rules/three_lane.pl                          one file decides in every lane
    --rules 0=rules/lanes_2.pl,1=rules/lanes_2_left.pl   the file of the lane the ego is in decides

A :class:`Rulebook` holds each file's solved policy and vocabulary, checked
against each other and against the road before any episode starts; it turns
the perceived tracks into the deciding model's state (whatever fluents its
vocabulary declares) and that state into the rules file's action and the
manoeuvre it maps to.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from ego_sim import vocabulary as voc
from ego_sim.errors import UserError
from ego_sim.policy.model import Policy
from ego_sim.policy.sandbox import Limits
from ego_sim.types import Surroundings, Track


@dataclass(frozen=True)
class Model:
    """One rules file: its solved policy and the vocabulary that gives its words a meaning."""

    rules: Path
    policy: Policy
    vocabulary: voc.Vocabulary

    def action(self, state: Mapping[str, bool]) -> str:
        return self.policy.action(state)

    def manoeuvre(self, action: str) -> str:
        return self.vocabulary.manoeuvre(action)


@dataclass(frozen=True)
class Rulebook:
    """The model of every lane of a road (``models[k]`` decides in lane k)."""

    models: tuple[Model, ...]

    @property
    def n_lanes(self) -> int:
        return len(self.models)

    def model(self, lane: int) -> Model:
        return self.models[min(max(lane, 0), self.n_lanes - 1)]

    def distinct(self) -> list[Model]:
        """Each model once, in lane order."""
        out: list[Model] = []
        for m in self.models:
            if all(m is not o for o in out):
                out.append(m)
        return out

    def state(
        self, tracks: Sequence[Track], lane: int, offset_in_lane_m: float, lane_width_m: float
    ) -> dict[str, bool]:
        """The deciding model's fluents, from ego-frame tracks (ground truth or the lidar tracker's)."""
        lane = min(max(lane, 0), self.n_lanes - 1)
        # Regions are laid out around the ego's lane, not its exact lateral position.
        cars = [(t.x_m, t.y_m + offset_in_lane_m, t.vx_mps) for t in tracks]
        return voc.evaluate_cars(
            self.model(lane).vocabulary, cars, ego_lane=lane, n_lanes=self.n_lanes, lane_width_m=lane_width_m
        )

    def decide(self, s: Surroundings) -> tuple[str, str]:
        """The deciding model's action in the surroundings, and its manoeuvre (``behavior.Decide``)."""
        model = self.model(s.lane)
        action = model.action(self.state(s.tracks, s.lane, s.offset_in_lane_m, s.lane_width_m))
        return action, model.manoeuvre(action)


def parse_rules(text: str, where: str = "--rules") -> dict[int | None, Path]:
    """``FILE`` -> ``{None: FILE}``; ``0=A,1=B`` -> ``{0: A, 1: B}``."""
    text = text.strip()
    if "=" not in text:
        if not text:
            raise UserError("no rules file given", where=where, hint="give FILE or LANE=FILE pairs like 0=a.pl,1=b.pl")
        return {None: Path(text)}
    out: dict[int | None, Path] = {}
    for part in text.split(","):
        lane_text, sep, file_text = part.partition("=")
        lane_text, file_text = lane_text.strip(), file_text.strip()
        if not sep or not lane_text.isdigit() or not file_text:
            raise UserError(
                f"{part.strip()!r} is not LANE=FILE",
                where=where,
                hint="write e.g. 0=rules/lanes_2.pl,1=rules/lanes_2_left.pl",
            )
        lane = int(lane_text)
        if lane in out:
            raise UserError(f"lane {lane} is given two rules files", where=where, hint="give each lane one file")
        out[lane] = Path(file_text)
    return out


def rules_text(rules: Mapping[int | None, Path]) -> str:
    """The inverse of :func:`parse_rules`."""
    if set(rules) == {None}:
        return str(rules[None])
    return ",".join(f"{lane}={path}" for lane, path in sorted(rules.items(), key=lambda kv: kv[0] or 0))


def load(
    rules: Mapping[int | None, Path],
    n_lanes: int,
    *,
    vocabulary: Path | None = None,
    gamma: float | None = None,
    epsilon: float | None = None,
    allow_unsafe: bool = False,
    limits: Limits | None = None,
    where: str = "--rules",
) -> Rulebook:
    """Solve every rules file and check it against its vocabulary and the road.

    Args:
        rules: ``{None: FILE}`` (every lane) or ``{lane: FILE}`` for every lane of the road.
        n_lanes: lanes of the road.
        vocabulary: overrides the vocabulary beside a single rules file (``--vocabulary``).
        limits: solve each file in a limited child process (see :func:`ego_sim.policy.solve`).

    Raises:
        UserError: a lane without a file or a file for a lane the road does not have, a rules
            file's word the vocabulary does not define (or the other way round), a manoeuvre
            impossible on the road, or a bad rules file.
    """
    from ego_sim.policy import DEFAULT_EPSILON, DEFAULT_GAMMA, check_executable, solve

    if None in rules and len(rules) > 1:
        raise UserError("give one rules file or LANE=FILE pairs, not both", where=where)
    if None not in rules:
        extra = sorted(k for k in rules if k is not None and k >= n_lanes)
        if extra:
            raise UserError(
                f"lane {extra[0]} does not exist on a {n_lanes}-lane road",
                where=where,
                hint=f"lanes are numbered 0 (rightmost) to {n_lanes - 1}",
            )
        missing = [k for k in range(n_lanes) if k not in rules]
        if missing:
            raise UserError(
                f"no rules file for lane {missing[0]} of the {n_lanes}-lane road",
                where=where,
                hint="give a LANE=FILE pair for every lane, or one file for all",
            )
        if vocabulary is not None:
            raise UserError(
                "--vocabulary names one vocabulary, but several rules files are given",
                where="--vocabulary",
                hint="put each file's vocabulary beside it as X.toml for X.pl",
            )
    solved: dict[Path, Model] = {}
    for path in rules.values():
        if path in solved:
            continue
        policy = solve(
            path,
            gamma=DEFAULT_GAMMA if gamma is None else gamma,
            epsilon=DEFAULT_EPSILON if epsilon is None else epsilon,
            allow_unsafe=allow_unsafe,
            limits=limits,
        )
        words = voc.for_rules(path, vocabulary)
        voc.check_rules(words, path, policy.fluents, policy.actions)
        check_executable(policy.actions, words.action_names(), where=path)
        voc.check_road(words, n_lanes)
        solved[path] = Model(path, policy, words)
    if None in rules:
        return Rulebook(models=(solved[rules[None]],) * n_lanes)
    return Rulebook(models=tuple(solved[rules[k]] for k in range(n_lanes)))
