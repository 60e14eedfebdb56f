"""Ground and compile an MDP-ProbLog program once; tabulate it for every (state, action).

The program is grounded once for all its queries (every fluent at time 1 and
every utility term) and compiled once into a Sentential Decision Diagram
(ProbLog's SDD back end, PySDD). The current-state fluents ``F(0)`` and the
actions enter as independent probabilistic facts, as in ``mdpproblog``; a
(state, action) pair is a weight assignment that sets each of them to 1 or 0.

Instead of one weighted model count per pair and query, the circuit is
evaluated once with weights that are numpy vectors over all K = 2^n * m pairs:
sums and products of the probability semiring act elementwise, so every node
of the SDD holds its value for all pairs at once.

Exactness without smoothing: a model count over a decomposable, deterministic
circuit may skip a variable that a branch leaves free only when that
variable's two weights sum to one. That holds for every fact here (p, 1 - p)
and for every state and action weight (1, 0) or (0, 1). The variables of a
multi-head annotated disjunction (weights (p_i, 1)) are never free: ProbLog
conjoins each query with the exactly-one constraint of every disjunction, and
a branch that left one of them free would admit a model breaking it.
:func:`tabulate` checks the first condition and refuses a program that breaks it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from problog.evaluator import SemiringProbability
from problog.logic import Term
from problog.sdd_formula import SDD

from ego_sim.errors import UserError
from ego_sim.policy.program import Program, _Locator, at_time, problog_errors
from ego_sim.types import FloatArray


@dataclass(frozen=True)
class Tabulation:
    """The MDP of a program, tabulated over states and actions.

    State k assigns fluent i the value bit i of k (fluent 0 is the least
    significant bit), the order ``mdpproblog`` uses for its state index.

    Attributes:
        fluents: fluent names, declaration order.
        actions: action names, declaration order.
        next_true: (2^n, m, n) P(fluent i holds at time 1 | state k, action a).
        reward: (2^n, m) expected immediate reward of action a in state k.
    """

    fluents: tuple[str, ...]
    actions: tuple[str, ...]
    next_true: FloatArray
    reward: FloatArray


def state_bits(n: int) -> np.ndarray:
    """(2^n, n) bool: row k holds bit i of k in column i."""
    k = np.arange(2**n, dtype=np.int64)[:, None]
    return ((k >> np.arange(n, dtype=np.int64)[None, :]) & 1).astype(bool)


def tabulate(program: Program) -> Tabulation:
    """Ground, compile and evaluate ``program`` once for all (state, action) pairs."""
    locate = _Locator(program.path, program.database)
    n, m = len(program.fluents), len(program.actions)
    current = [at_time(f, 0) for f in program.fluents]
    following = [at_time(f, 1) for f in program.fluents]
    database = program.database
    # A utility of an action or of a current fluent needs no inference: its probability is the given 0 or 1.
    given_terms = {*current, *program.actions}
    inferred = [(term, u) for term, u in program.utilities if term not in given_terms]
    utility_terms = [term for term, _ in inferred]
    queries = list(dict.fromkeys([*following, *utility_terms]))

    with problog_errors(locate):
        ground = program.engine.ground_all(database, queries=queries)
        sdd = SDD.create_from(ground)
        weights = sdd.extract_weights(SemiringProbability())

    names = {name: key for name, key in sdd.queries()}
    # The added F(0) and action facts are atoms named by their term; those no query reaches are absent.
    given_atoms: dict[Term, list[int]] = {}
    for key, node, kind in sdd:
        if kind == "atom" and node.name is not None:
            given_atoms.setdefault(node.name, []).append(key)
    n_pairs = 2**n * m
    bits = state_bits(n)
    # Pair p = k * m + a: state k, action a.
    pos: dict[int, Any] = {}
    neg: dict[int, Any] = {}
    for key, (w_pos, w_neg) in weights.items():
        var = sdd.atom2var.get(key)
        if var is not None:
            pos[var], neg[var] = float(w_pos), float(w_neg)
    given: list[tuple[Term, FloatArray]] = [
        (term, np.repeat(bits[:, i].astype(np.float64), m)) for i, term in enumerate(current)
    ]
    action_index = np.tile(np.arange(m), 2**n)
    given += [(term, (action_index == j).astype(np.float64)) for j, term in enumerate(program.actions)]
    for term, on in given:
        var = _fact_variable(sdd, given_atoms.get(term, []), term, locate)
        if var is not None:
            pos[var], neg[var] = on, 1.0 - on

    ad_vars = _disjunction_variables(sdd)
    for var in pos:
        if var in ad_vars or isinstance(pos[var], np.ndarray):
            continue
        if abs(pos[var] + neg[var] - 1.0) > 1e-12:
            raise UserError(
                "the program has a weighted atom this solver cannot tabulate exactly"
                f" (weights {pos[var]:g}, {neg[var]:g})",
                where=program.path,
            )

    manager = sdd.get_manager()
    constraint = sdd.get_constraint_inode()
    roots: list[Any] = [constraint]
    for term in (*following, *utility_terms):
        key = names.get(term)
        if key is None:  # ProbLog proved the query false
            roots.append(None)
        elif key == 0:  # ... or true
            roots.append(constraint)
        else:
            roots.append(manager.conjoin(sdd.get_inode(key), constraint))
    values = _evaluate(roots, pos, neg, n_pairs)
    z = values[0]
    if np.any(z <= 0.0):
        raise UserError(
            "the program is inconsistent for some state and action (its worlds have probability 0)",
            where=program.path,
        )
    marginals = [v / z for v in values[1:]]

    next_true = np.stack(marginals[:n], axis=-1).reshape(2**n, m, n)
    reward = np.zeros(n_pairs)
    for (_, utility), p in zip(inferred, marginals[n:], strict=True):
        reward += utility * p
    indicator = dict(given)
    for term, utility in program.utilities:
        if term in given_terms:
            reward += utility * indicator[term]
    return Tabulation(
        fluents=tuple(str(f) for f in program.fluents),
        actions=tuple(str(a) for a in program.actions),
        next_true=np.clip(next_true, 0.0, 1.0),
        reward=reward.reshape(2**n, m),
    )


def _fact_variable(sdd: Any, keys: list[int], term: Term, locate: _Locator) -> int | None:
    """The SDD variable of the F(0) or action fact added for ``term`` (None if no query depends on it)."""
    if not keys:
        return None
    if len(keys) > 1:
        raise UserError(f"the program also defines {term}, which must be a plain given fact", where=locate.path)
    var = sdd.atom2var.get(keys[0])
    return None if var is None else int(var)


def _disjunction_variables(sdd: Any) -> set[int]:
    out: set[int] = set()
    for constraint in sdd.constraints():
        nodes = getattr(constraint, "get_nodes", None)
        if nodes is None:
            continue
        for key in nodes():
            var = sdd.atom2var.get(key)
            if var is not None:
                out.add(int(var))
    return out


def _evaluate(roots: list[Any], pos: dict[int, Any], neg: dict[int, Any], n_pairs: int) -> list[FloatArray]:
    """Weighted model counts of SDD ``roots`` for all pairs, in one bottom-up pass.

    Each node's value is a scalar (the same for every pair) or an (n_pairs,)
    vector; the probability semiring's + and * act elementwise. A node's
    value is dropped once every parent has used it, so memory follows the
    circuit's width, not its size.
    """
    order: list[Any] = []  # children before parents
    elements: dict[int, list[tuple[Any, Any]]] = {}
    uses: dict[int, int] = {}
    expanded_ids: set[int] = set()
    for root in roots:
        if root is None:
            continue
        stack: list[tuple[Any, bool]] = [(root, False)]
        while stack:
            node, done = stack.pop()
            if done:
                order.append(node)
                continue
            if node.id in expanded_ids:
                continue
            expanded_ids.add(node.id)
            stack.append((node, True))
            if node.is_decision():
                pairs = elements[node.id] = list(node.elements())
                for child in (c for pair in pairs for c in pair):
                    uses[child.id] = uses.get(child.id, 0) + 1
                    if child.id not in expanded_ids:
                        stack.append((child, False))

    keep = {root.id for root in roots if root is not None}
    value: dict[int, Any] = {}
    for node in order:
        nid = node.id
        if node.is_true():
            value[nid] = 1.0
        elif node.is_false():
            value[nid] = 0.0
        elif node.is_literal():
            literal = node.literal
            value[nid] = pos[literal] if literal > 0 else neg[-literal]
        else:
            total: Any = 0.0
            for prime, sub in elements.pop(nid):
                total = total + value[prime.id] * value[sub.id]
                for child in (prime.id, sub.id):
                    uses[child] -= 1
                    if uses[child] == 0 and child not in keep:
                        del value[child]
            value[nid] = total
    out: list[FloatArray] = []
    for root in roots:
        result = 0.0 if root is None else value[root.id]
        out.append(np.broadcast_to(np.asarray(result, dtype=np.float64), (n_pairs,)).copy())
    return out
