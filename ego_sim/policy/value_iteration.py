"""Vectorised value iteration over a tabulated factored MDP (numpy only).

The transition is factored as in MDP-ProbLog: given state s and action a the
next-state fluents are independent, so

    P(s' | s, a) = prod_i  p_i(s, a)^{s'_i} (1 - p_i(s, a))^{1 - s'_i},

with p_i(s, a) = ``next_true[s, a, i]``. A Bellman backup needs, for every
(s, a), the expectation of V under that product, which is a tensor
contraction: V (one axis per next-state fluent) times one factor per fluent.
Three ways to compute it, all exact:

* small state spaces (2^n * m * 2^n <= ``MAX_DENSE_MATRIX``) build the
  transition matrix once; a backup is one matrix product;
* otherwise the next-state fluents are summed out one at a time (variable
  elimination, one ``numpy.einsum`` per fluent). A factor depends only on the
  current fluents p_i really varies with (its *parents*, read off the table),
  so for the sparse dependencies of a factored program a backup costs about
  n * 2^(n + parents) operations instead of 4^n;
* a program whose elimination would need an array larger than
  ``MAX_INTERMEDIATE`` (every fluent depending on all others, large n) is
  contracted chunk by chunk instead (:func:`_expect_dense`).

Stopping rule: starting from V_0 = 0, iterate V_{k+1} = max_a (R + gamma *
E[V_k]). Stop at the first k with max_s |V_{k+1}(s) - V_k(s)| < epsilon *
(1 - gamma) / (2 * gamma). Then ||V_{k+1} - V*|| < epsilon / 2 and the policy
greedy with respect to V_{k+1} is epsilon-optimal (Puterman 1994, Thm.
6.3.1). One more backup gives that policy's Q-table Q = R + gamma *
E[V_{k+1}]; the returned V is the Q-value of the chosen action, so
``V[s] == Q[s, policy[s]]`` exactly and ||V - V*|| < gamma * epsilon / 2.
``iterations`` counts every backup, this last one included.

Tie-break: in each state, the first action in declaration order whose
Q-value is within ``TIE_TOLERANCE`` of the best one.
"""

from __future__ import annotations

import math
import string
from dataclasses import dataclass

import numpy as np

from ego_sim.errors import UserError
from ego_sim.types import FloatArray

TIE_TOLERANCE = 1e-9
"""Q-values closer than this [reward units] count as tied; the action declared first wins."""

DEPENDENCY_TOLERANCE = 1e-12
"""A marginal that changes by no more than this when a current fluent flips does not depend on it."""

MAX_INTERMEDIATE = 2**24
"""Largest array (elements) a contraction may build before the solver switches to chunks."""

MAX_DENSE_MATRIX = 2**18
"""Transition matrices up to this many entries (2^n * m * 2^n) are built outright: a backup is then one
matrix product, cheaper than any contraction for small state spaces."""

MAX_ITERATIONS = 1_000_000
"""Most Bellman backups the stopping rule may need before a solve is refused (see :func:`iteration_bound`).
The paper's program runs a million backups in about 8 s; gamma = 0.999999999 would need about 4.5e10."""

_LETTERS = string.ascii_letters  # 52 einsum subscripts: up to 26 fluents (the loader allows 16)


@dataclass(frozen=True)
class Solution:
    """Result of value iteration.

    Attributes:
        values: (2^n,) V.
        q: (2^n, m) Q-table.
        choice: (2^n,) index of the chosen action (tie-break applied).
        iterations: Bellman backups performed.
    """

    values: FloatArray
    q: FloatArray
    choice: np.ndarray
    iterations: int


def greedy(q: FloatArray) -> np.ndarray:
    """Per state, the first action whose Q-value is within TIE_TOLERANCE of the best."""
    best = q.max(axis=1, keepdims=True)
    return np.argmax(q >= best - TIE_TOLERANCE, axis=1)


class _Expectation:
    """E[V(s') | s, a] for all states s and one action a, V given per next state.

    Sums out the next-state fluents one at a time (variable elimination):
    multiplying by fluent i's factor, over (s'_i, parents of i), and summing
    s'_i replaces s'_i by i's parents in the running tensor's axes. The order
    is greedy, always the fluent whose elimination leaves the smallest tensor.
    """

    def __init__(self, next_true: FloatArray):
        # next_true: (2^n, n) marginals of one action
        self.n = n = next_true.shape[1]
        self.p = next_true
        tensors = next_true.T.reshape((n,) + (2,) * n)  # axis j of a state tensor is bit n - 1 - j
        factors: dict[int, tuple[np.ndarray, str]] = {}
        for i in range(n):
            table = tensors[i]
            parents = [j for j in range(n - 1, -1, -1) if _varies(table, n - 1 - j)]
            index = tuple(slice(None) if (n - 1 - axis) in parents else 0 for axis in range(n))
            reduced = table[index]  # axes: parents, most significant first
            factors[i] = (np.stack([1.0 - reduced, reduced]), "".join(_LETTERS[n + j] for j in parents))
        subscripts = "".join(_LETTERS[i] for i in range(n - 1, -1, -1))
        self.steps: list[tuple[str, np.ndarray]] = []
        largest = 2**n
        remaining = set(range(n))
        while remaining:

            def scope_after(i: int, current: str = subscripts) -> str:
                kept = current.replace(_LETTERS[i], "")
                return kept + "".join(c for c in factors[i][1] if c not in kept)

            i = min(sorted(remaining), key=lambda i: len(scope_after(i)))
            after = scope_after(i)
            self.steps.append((f"{subscripts},{_LETTERS[i]}{factors[i][1]}->{after}", factors[i][0]))
            largest = max(largest, 2 ** len(set(subscripts + factors[i][1])))
            subscripts = after
            remaining.remove(i)
        self.kept = sorted((ord_bit(c, n) for c in subscripts), reverse=True)
        self.final = f"{subscripts}->" + "".join(_LETTERS[n + j] for j in self.kept)
        self.dense = largest > MAX_INTERMEDIATE
        shape = [1] * n
        for j in self.kept:
            shape[n - 1 - j] = 2
        self.shape = tuple(shape)

    def __call__(self, values: FloatArray) -> FloatArray:
        n = self.n
        if self.dense:
            return _expect_dense(self.p, values)
        tensor = values.reshape((2,) * n)
        for expression, factor in self.steps:
            tensor = np.einsum(expression, tensor, factor)
        tensor = np.einsum(self.final, tensor)
        return np.broadcast_to(np.reshape(tensor, self.shape), (2,) * n).reshape(-1)


def ord_bit(letter: str, n: int) -> int:
    """The current-state bit an einsum letter of a parent stands for."""
    return _LETTERS.index(letter) - n


def _varies(table: FloatArray, axis: int) -> bool:
    flipped = np.flip(table, axis=axis)
    return bool(np.max(np.abs(table - flipped)) > DEPENDENCY_TOLERANCE)


def _expect_dense(p: FloatArray, values: FloatArray) -> FloatArray:
    """E[V(s')] for all states by successive halving, in chunks of states (any dependency)."""
    n_states, n = p.shape
    chunk = max(1, MAX_INTERMEDIATE // max(1, n_states))
    out = np.empty(n_states)
    for start in range(0, n_states, chunk):
        stop = min(n_states, start + chunk)
        x = np.broadcast_to(values, (stop - start, n_states))
        for bit in range(n - 1, -1, -1):
            half = x.shape[1] // 2
            on = p[start:stop, bit, None]
            x = x[:, :half] * (1.0 - on) + x[:, half:] * on
        out[start:stop] = x[:, 0]
    return out


def transition_matrix(next_true: FloatArray) -> FloatArray:
    """(2^n * m, 2^n) P(s' | s, a), row k * m + a: the product of the per-fluent marginals."""
    n_states, m, n = next_true.shape
    p = next_true.reshape(n_states * m, n)
    matrix = np.ones((n_states * m, 1))
    for i in range(n):  # after step i the columns run over bits 0..i, bit i most significant
        on = p[:, i, None]
        matrix = np.concatenate([matrix * (1.0 - on), matrix * on], axis=1)
    return matrix


def _threshold(gamma: float, epsilon: float) -> float:
    """The stopping rule's bound on max |V_{k+1} - V_k| (module docstring)."""
    return math.inf if gamma == 0.0 else epsilon * (1.0 - gamma) / (2.0 * gamma)


def iteration_bound(span: float, *, gamma: float, epsilon: float) -> float:
    """Backups the stopping rule needs at most, for rewards with max |R| = ``span``.

    From V_0 = 0, |V_{k+1} - V_k| <= gamma^k * span, which is below the threshold
    epsilon * (1 - gamma) / (2 * gamma) once k > log(threshold / span) / log(gamma);
    one backup more gives the Q-table, and one more is kept for rounding.
    """
    threshold = _threshold(gamma, epsilon)
    if gamma == 0.0 or span <= threshold:
        return 1.0
    if threshold <= 0.0:  # epsilon * (1 - gamma) underflows
        return math.inf
    return float(math.ceil(math.log(threshold / span) / math.log(gamma)) + 2)


def check_rewards(reward: FloatArray, gamma: float, *, where: str | None = None) -> None:
    """Refuse expected rewards, or values up to max |R| / (1 - gamma), beyond floating point."""
    span = float(np.max(np.abs(reward))) if reward.size else 0.0
    if not math.isfinite(span):
        raise UserError(
            "the expected rewards are not finite: the utilities add up beyond floating point (about 1.8e308)",
            where=where,
            hint="scale the utilities down",
        )
    if not span / (1.0 - gamma) < 1e300:  # a margin below the largest float for the backups' rounding
        raise UserError(
            f"with max |reward| = {span:g} and gamma = {gamma:g} the values, up to max |reward| / (1 - gamma),"
            " go beyond floating point",
            where=where,
            hint="scale the utilities down",
        )


def solve_tabulated(
    next_true: FloatArray, reward: FloatArray, *, gamma: float, epsilon: float, where: str | None = None
) -> Solution:
    """Value iteration on a tabulated factored MDP; see the module docstring for the stopping rule.

    Raises:
        UserError: rewards or values beyond floating point (naming ``where``), or a gamma
            whose iteration bound exceeds MAX_ITERATIONS.

    Args:
        next_true: (2^n, m, n) P(fluent i true next | state, action).
        reward: (2^n, m) expected immediate reward.
        gamma: discount factor in [0, 1).
        epsilon: the greedy policy's optimality gap [reward units], > 0.
        where: the rules file, for messages.
    """
    n_states, m = reward.shape
    check_rewards(reward, gamma, where=where)
    span = float(np.max(np.abs(reward))) if reward.size else 0.0
    bound = iteration_bound(span, gamma=gamma, epsilon=epsilon)
    if bound > MAX_ITERATIONS:
        raise UserError(
            f"gamma = {gamma!r} needs up to {bound:.2g} value-iteration backups to reach epsilon = {epsilon:g}"
            f" (max |reward| = {span:g}); at most {MAX_ITERATIONS:.0e} are allowed",
            where="--gamma",
            hint="use a smaller gamma or a larger epsilon",
        )
    if n_states * m * n_states <= MAX_DENSE_MATRIX:
        discounted = gamma * transition_matrix(next_true)
        flat_reward = reward.reshape(-1)

        def backup(values: FloatArray) -> FloatArray:
            return (discounted @ values + flat_reward).reshape(n_states, m)

    else:
        expectations = [_Expectation(next_true[:, a, :]) for a in range(m)]

        def backup(values: FloatArray) -> FloatArray:
            return reward + gamma * np.stack([expect(values) for expect in expectations], axis=1)

    threshold = _threshold(gamma, epsilon)
    limit = int(bound) + 1000
    rows = np.arange(n_states)
    if gamma == 0.0:  # Q is the immediate reward; one backup is exact
        q = reward.copy()
        choice = greedy(q)
        return Solution(values=q[rows, choice], q=q, choice=choice, iterations=1)
    values = np.zeros(n_states)
    for iteration in range(1, limit + 1):
        updated = backup(values).max(axis=1)
        residual = float(np.max(np.abs(updated - values)))
        values = updated
        if residual < threshold:
            # The policy greedy with respect to V_{k+1} is the epsilon-optimal one: one more backup.
            q = backup(values)
            choice = greedy(q)
            return Solution(values=q[rows, choice], q=q, choice=choice, iterations=iteration + 1)
    raise UserError(
        f"value iteration did not reach epsilon = {epsilon:g} in {limit} iterations"
        " (the tolerance is below the floating-point resolution of the values)",
        where="--epsilon",
        hint="use a larger epsilon",
    )
