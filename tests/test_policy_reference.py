"""ego_sim.policy against the reference implementation, mdpproblog 0.3.0, on several programs.

mdpproblog orders fluents and actions by name, sweeps Gauss-Seidel and breaks
ties towards the last action; ego_sim keeps declaration order and sweeps
Jacobi. Run to a tight tolerance both reach the same V*, so values agree to
1e-6 and, where no two actions are within 1e-6, so do the policies.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import Policy, solve

mdpproblog_mdp = pytest.importorskip("mdpproblog.mdp")
mdpproblog_vi = pytest.importorskip("mdpproblog.value_iteration")

TIGHT = 1e-9

VARIANT = """
% The paper's structure, other numbers.
state_fluent(free_N). state_fluent(free_NW). state_fluent(free_SW). state_fluent(free_W).
action(keep_distance). action(overtaking). action(steady_motion).
0.8::free_N(1) :- free_NW(0), free_W(0), overtaking.
0.1::free_N(1) :- not(free_NW(0)), overtaking.
0.2::free_N(1) :- not(free_W(0)), overtaking.
0.85::free_N(1) :- free_N(0), steady_motion.
0.15::free_N(1) :- not(free_N(0)), steady_motion.
0.7::free_N(1) :- free_N(0), keep_distance.
0.35::free_N(1) :- not(free_N(0)), keep_distance.
0.8::free_NW(1) :- free_NW(0).
0.3::free_NW(1) :- not(free_NW(0)), free_SW(0).
0.95::free_W(1) :- free_W(0).
0.2::free_W(1) :- not(free_W(0)).
0.6::free_SW(1) :- free_SW(0).
0.25::free_SW(1) :- not(free_SW(0)), keep_distance.
utility(free_N(1), 8).
utility(rear_crash(1), -50).
utility(side_crash(1), -20).
utility(keep_distance, -4).
utility(overtaking, -2).
0.9::rear_crash(1) :- not(free_N(1)), steady_motion.
0.7::rear_crash(1) :- not(free_NW(1)), overtaking.
0.8::side_crash(1) :- not(free_W(1)), overtaking.
0.5::side_crash(1) :- not(free_SW(1)), overtaking.
"""

AUXILIARY = """
% Five fluents, an auxiliary probabilistic fact shared by several rules, a
% deterministic rule, a disjunctive body and utilities of a time-0 fluent and of
% the auxiliary fact itself.
state_fluent(a). state_fluent(b). state_fluent(c). state_fluent(d). state_fluent(e).
action(stay). action(left). action(right).
0.3::gust.
0.8::a(1) :- a(0), \\+ gust.
0.4::a(1) :- b(0), left.
0.7::b(1) :- a(0), right.
0.2::b(1) :- not(b(0)).
0.6::c(1) :- c(0) ; d(0), stay.
0.9::d(1) :- e(0), not(left).
0.5::d(1) :- gust, d(0).
e(1) :- d(0), right.
0.75::e(1) :- not(e(0)).
0.1::e(1) :- e(0), stay.
0.6::tip(1) :- not(c(1)), left.
utility(a(1), 3).
utility(c(1), -2).
utility(d(0), 1.5).
utility(tip(1), -4).
utility(left, -0.5).
utility(right, -0.7).
utility(gust, -1).
"""

DISJUNCTION = """
% Annotated disjunctions: one over an auxiliary atom, one over next-state fluents.
state_fluent(x). state_fluent(y). state_fluent(z).
action(go). action(wait). action(turn).
0.5::weather(dry); 0.3::weather(wet).
0.2::x(1); 0.5::y(1) :- go.
0.9::x(1) :- x(0), weather(dry), wait.
0.4::y(1) :- y(0), weather(wet).
0.3::y(1) :- not(x(0)), turn.
0.7::z(1) :- x(0), y(0), turn.
0.3::z(1) :- z(0).
0.6::z(1) :- weather(wet), wait.
utility(x(1), 2).
utility(y(1), 1).
utility(z(1), 4).
utility(go, -0.3).
utility(turn, -1).
"""


def generated(n: int, m: int, seed: int) -> str:
    """A factored program: fluent i depends on itself, its neighbour and the action."""
    rng = random.Random(seed)
    lines = [f"state_fluent(f{i})." for i in range(n)] + [f"action(a{j})." for j in range(m)]
    for i in range(n):
        k = (i + 1) % n
        lines.append(f"{rng.uniform(0.5, 0.95):.3f}::f{i}(1) :- f{i}(0).")
        for j in range(m):
            if rng.random() < 0.6:
                lines.append(f"{rng.uniform(0.05, 0.6):.3f}::f{i}(1) :- not(f{i}(0)), f{k}(0), a{j}.")
        lines.append(f"utility(f{i}(1), {rng.uniform(-3, 3):.2f}).")
    for j in range(m):
        lines.append(f"utility(a{j}, {rng.uniform(-1.5, 0):.2f}).")
    lines.append(f"0.7::bump(1) :- not(f0(1)), not(f{n - 1}(1)), a0.")
    lines.append("utility(bump(1), -6).")
    return "\n".join(lines) + "\n"


def reference(text: str, gamma: float) -> tuple[dict[tuple[bool, ...], float], dict[tuple[bool, ...], str], list[str]]:
    """mdpproblog's V and policy keyed by the state as a tuple of bools in mdpproblog's fluent order."""
    mdp = mdpproblog_mdp.MDP(text)
    values, policy, _ = mdpproblog_vi.ValueIteration(mdp).run(gamma=gamma, epsilon=TIGHT)
    names = [str(f) for f in mdp.state_fluents()]
    v: dict[tuple[bool, ...], float] = {}
    pi: dict[tuple[bool, ...], str] = {}
    for state, value in values.items():
        key = tuple(bool(bit) for _, bit in state)
        v[key] = value
        pi[key] = str(policy[state])
    return v, pi, names


def compare(policy: Policy, text: str, gamma: float) -> None:
    ref_values, ref_policy, names = reference(text, gamma)
    assert sorted(names) == sorted(policy.fluents)
    assert len(ref_values) == 2 ** len(policy.fluents)
    order = [policy.fluents.index(name) for name in names]
    decided = 0
    for k in range(policy.states.shape[0]):
        key = tuple(bool(policy.states[k, i]) for i in order)
        assert policy.values[k] == pytest.approx(ref_values[key], abs=1e-6)
        q = np.sort(policy.q[k])
        if len(q) == 1 or q[-1] - q[-2] > 1e-6:
            assert policy.actions[int(policy.choice[k])] == ref_policy[key]
            decided += 1
    assert decided == policy.states.shape[0], "a test program should have no near-ties"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "program.pl"
    path.write_text(text)
    return path


def test_paper_program_matches_mdpproblog() -> None:
    compare(solve(DEFAULT_RULES, epsilon=TIGHT), DEFAULT_RULES.read_text(), 0.9)


@pytest.mark.parametrize("gamma", [0.5, 0.95])
def test_other_probabilities_and_utilities(tmp_path: Path, gamma: float) -> None:
    compare(solve(_write(tmp_path, VARIANT), gamma=gamma, epsilon=TIGHT), VARIANT, gamma)


def test_auxiliary_fact_and_five_fluents(tmp_path: Path) -> None:
    compare(solve(_write(tmp_path, AUXILIARY), epsilon=TIGHT), AUXILIARY, 0.9)


def test_annotated_disjunctions(tmp_path: Path) -> None:
    compare(solve(_write(tmp_path, DISJUNCTION), epsilon=TIGHT), DISJUNCTION, 0.9)


def test_generated_six_fluents_four_actions(tmp_path: Path) -> None:
    text = generated(6, 4, seed=3)
    compare(solve(_write(tmp_path, text), epsilon=TIGHT), text, 0.9)


def test_generated_four_fluents_three_actions(tmp_path: Path) -> None:
    text = generated(4, 3, seed=11)
    compare(solve(_write(tmp_path, text), epsilon=TIGHT), text, 0.9)


def test_tabulation_matches_mdpproblog_per_pair(tmp_path: Path) -> None:
    """The one-pass vector evaluation gives mdpproblog's per-(state, action) marginals and rewards."""
    from ego_sim.policy.compiler import tabulate
    from ego_sim.policy.program import load

    table = tabulate(load(_write(tmp_path, DISJUNCTION)))
    mdp = mdpproblog_mdp.MDP(DISJUNCTION)
    fluents = [str(f) for f in mdp.state_fluents()]
    actions = [str(a) for a in mdp.actions()]
    for k in range(2 ** len(fluents)):
        bits = {f: (k >> i) & 1 for i, f in enumerate(table.fluents)}
        state = {mdpproblog_fluent(mdp, f): bits[f] for f in fluents}
        for a_name in actions:
            action = {t: int(str(t) == a_name) for t in mdp.actions()}
            a = table.actions.index(a_name)
            marginals = dict((str(t), p) for t, p in mdp.transition(state, action))
            for i, f in enumerate(table.fluents):
                assert table.next_true[k, a, i] == pytest.approx(marginals[f"{f}(1)"], abs=1e-12)
            assert table.reward[k, a] == pytest.approx(mdp.reward(state, action), abs=1e-12)


def mdpproblog_fluent(mdp: object, name: str) -> object:
    for term in mdp.current_state_fluents():  # type: ignore[attr-defined]
        if str(term) == f"{name}(0)":
            return term
    raise KeyError(name)
