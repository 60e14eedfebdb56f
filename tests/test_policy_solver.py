"""Value iteration internals: the factored expectation, the stopping rule and the tie-break."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ego_sim.policy import solve
from ego_sim.policy import value_iteration as vi
from ego_sim.policy.compiler import state_bits


def _random_marginals(rng: np.random.Generator, n: int, m: int, parents: int | None) -> np.ndarray:
    """(2^n, m, n) marginals; fluent i depends on ``parents`` random current fluents (None: on all)."""
    bits = state_bits(n)
    out = np.empty((2**n, m, n))
    for a in range(m):
        for i in range(n):
            chosen = np.arange(n) if parents is None else rng.choice(n, size=parents, replace=False)
            table = rng.uniform(0.05, 0.95, size=2 ** len(chosen))
            index = (bits[:, chosen] * (1 << np.arange(len(chosen)))).sum(axis=1)
            out[:, a, i] = table[index]
    return out


def _brute_force_expectation(p: np.ndarray, values: np.ndarray) -> np.ndarray:
    """E[V(s')] by enumerating every successor: prod_i p_i^{s'_i} (1 - p_i)^{1 - s'_i}."""
    n = p.shape[1]
    bits = state_bits(n).astype(float)  # (2^n successors, n)
    probability = np.prod(bits[None] * p[:, None, :] + (1 - bits[None]) * (1 - p[:, None, :]), axis=2)
    return probability @ values


@pytest.mark.parametrize(("n", "parents"), [(1, 1), (3, 1), (5, 2), (6, None)])
def test_factored_expectation_matches_enumeration(n: int, parents: int | None) -> None:
    rng = np.random.default_rng(7)
    p = _random_marginals(rng, n, 1, parents)[:, 0, :]
    values = rng.normal(size=2**n)
    expected = _brute_force_expectation(p, values)
    assert vi._Expectation(p)(values) == pytest.approx(expected, abs=1e-12)
    assert vi._expect_dense(p, values) == pytest.approx(expected, abs=1e-12)


def test_expectation_uses_only_real_parents() -> None:
    rng = np.random.default_rng(3)
    p = _random_marginals(rng, 8, 1, 1)[:, 0, :]
    expectation = vi._Expectation(p)
    assert not expectation.dense
    assert all(factor.ndim <= 2 for _, factor in expectation.steps)  # (next value, one parent)


def test_dense_fallback_when_the_contraction_is_too_big(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(5)
    p = _random_marginals(rng, 6, 1, None)[:, 0, :]
    values = rng.normal(size=64)
    monkeypatch.setattr(vi, "MAX_INTERMEDIATE", 2**7)
    expectation = vi._Expectation(p)
    assert expectation.dense
    assert expectation(values) == pytest.approx(_brute_force_expectation(p, values), abs=1e-12)


def test_transition_matrix_rows_are_distributions() -> None:
    rng = np.random.default_rng(2)
    p = _random_marginals(rng, 4, 3, 2)
    matrix = vi.transition_matrix(p)
    assert matrix.shape == (16 * 3, 16)
    assert matrix.sum(axis=1) == pytest.approx(np.ones(48))
    values = rng.normal(size=16)
    assert matrix @ values == pytest.approx(_brute_force_expectation(p.reshape(48, 4), values))


def _exact_policy_value(p: np.ndarray, reward: np.ndarray, choice: np.ndarray, gamma: float) -> np.ndarray:
    n_states, m, _ = p.shape
    matrix = vi.transition_matrix(p).reshape(n_states, m, n_states)
    rows = np.arange(n_states)
    return np.linalg.solve(np.eye(n_states) - gamma * matrix[rows, choice], reward[rows, choice])


@pytest.mark.parametrize("epsilon", [1e-1, 1e-4, 1e-9])
def test_stopping_rule_gives_an_epsilon_optimal_policy(epsilon: float) -> None:
    rng = np.random.default_rng(11)
    gamma = 0.9
    p = _random_marginals(rng, 5, 3, 2)
    reward = rng.uniform(-10, 5, size=(32, 3))
    loose = vi.solve_tabulated(p, reward, gamma=gamma, epsilon=epsilon)
    optimal = vi.solve_tabulated(p, reward, gamma=gamma, epsilon=1e-12)
    v_star = _exact_policy_value(p, reward, optimal.choice, gamma)
    assert optimal.values == pytest.approx(v_star, abs=1e-9)
    assert np.max(np.abs(loose.values - v_star)) < epsilon / 2
    v_loose_policy = _exact_policy_value(p, reward, loose.choice, gamma)
    assert np.all(v_loose_policy >= v_star - epsilon)
    assert np.array_equal(loose.values, loose.q[np.arange(32), loose.choice])


def test_both_backup_paths_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(4)
    p = _random_marginals(rng, 5, 2, 2)
    reward = rng.uniform(-3, 3, size=(32, 2))
    by_matrix = vi.solve_tabulated(p, reward, gamma=0.8, epsilon=1e-10)
    monkeypatch.setattr(vi, "MAX_DENSE_MATRIX", 0)
    by_contraction = vi.solve_tabulated(p, reward, gamma=0.8, epsilon=1e-10)
    assert by_contraction.values == pytest.approx(by_matrix.values, abs=1e-12)
    assert by_contraction.iterations == by_matrix.iterations


def test_gamma_zero_is_the_immediate_reward() -> None:
    rng = np.random.default_rng(1)
    p = _random_marginals(rng, 3, 2, 1)
    reward = rng.uniform(-1, 1, size=(8, 2))
    solution = vi.solve_tabulated(p, reward, gamma=0.0, epsilon=1e-9)
    assert solution.iterations == 1
    assert np.array_equal(solution.q, reward)


def test_ties_go_to_the_action_declared_first() -> None:
    q = np.array([[1.0, 1.0, 0.0], [0.0, 2.0, 2.0 + 1e-12], [3.0, 3.0 + 1e-6, 0.0]])
    assert vi.greedy(q).tolist() == [0, 1, 1]


def test_tie_break_follows_declaration_not_name_order(tmp_path: Path) -> None:
    """Two actions with identical effects: the one declared first wins, whatever its name."""
    path = tmp_path / "twins.pl"
    path.write_text(
        "state_fluent(s).\naction(zeta).\naction(alpha).\n"
        "0.7::s(1) :- s(0).\n0.4::s(1) :- not(s(0)).\nutility(s(1), 2).\n"
    )
    policy = solve(path)
    assert policy.actions == ("zeta", "alpha")
    assert {policy.action({"s": b}) for b in (True, False)} == {"zeta"}


def test_twelve_fluents_four_actions(tmp_path: Path) -> None:
    """A 4096-state factored program solves through the contraction path and matches a brute-force backup."""
    lines = [f"state_fluent(f{i})." for i in range(12)] + [f"action(a{j})." for j in range(4)]
    for i in range(12):
        lines.append(f"0.8::f{i}(1) :- f{i}(0).")
        for j in range(4):
            lines.append(f"0.{j + 2}::f{i}(1) :- not(f{i}(0)), f{(i + 1) % 12}(0), a{j}.")
        lines.append(f"utility(f{i}(1), {(-1) ** i * (i % 3 + 1)}).")
    lines += [f"utility(a{j}, -{j}.5)." for j in range(4)]
    path = tmp_path / "twelve.pl"
    path.write_text("\n".join(lines) + "\n")
    policy = solve(path)
    assert policy.states.shape == (4096, 12)
    from ego_sim.policy.compiler import tabulate
    from ego_sim.policy.program import load

    table = tabulate(load(path))
    k = np.random.default_rng(9).choice(4096, size=20, replace=False)
    for a in range(4):
        expected = table.reward[k, a] + 0.9 * _brute_force_expectation(table.next_true[k, a, :], policy.values)
        assert policy.q[k, a] == pytest.approx(expected, abs=1e-8)
