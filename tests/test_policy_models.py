"""The shipped models beside the paper's: their vocabularies, their policies, and mdpproblog's agreement.

Each model's comments state its policy; here it is written once more as a
plain function of the state and checked in every state the model decides in
(where its in_lane fluents hold as they do on the road). The same programs
solved by the reference implementation, mdpproblog 0.3.0, give the same policy.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Mapping

import numpy as np
import pytest
from test_policy_reference import TIGHT, compare, mdpproblog_fluent

from ego_sim import vocabulary as voc
from ego_sim.paths import RULES_DIR
from ego_sim.policy import Policy, solve

mdpproblog_mdp = pytest.importorskip("mdpproblog.mdp")

State = Mapping[str, bool]


def _right_lane_pair(s: State) -> str:
    if s["free_NE"]:
        return "cruise"
    return "change_lane" if s["free_NW"] and s["free_W"] and s["free_SW"] else "keep_distance"


def _left_lane_pair(s: State) -> str:
    if s["free_NE"] and s["free_E"] and s["free_SE"]:
        return "change_lane"
    return "cruise" if s["free_NW"] else "keep_distance"


def _three_lane(s: State) -> str:
    right_clear = s["free_NE"] and s["free_E"] and s["free_SE"]
    if right_clear and not s["in_right_lane"] and not s["slower_N"]:
        return "change_right"
    if s["free_N"]:
        return "steady_motion"
    left_clear = s["free_NW"] and s["free_W"] and s["free_SW"]
    if s["slower_N"] and left_clear and not s["in_left_lane"]:
        return "change_left"
    return "keep_distance"


def _three_lane_decides(s: State) -> bool:
    """States that occur: not in both outer lanes, and a slower car ahead only with a car ahead."""
    return not (s["in_right_lane"] and s["in_left_lane"]) and not (s["free_N"] and s["slower_N"])


MODELS: dict[str, tuple[int, Callable[[State], str], Callable[[State], bool]]] = {
    # file: (lanes of its road, intended policy, the states it decides in)
    "lanes_2.pl": (2, _right_lane_pair, lambda s: s["right_lane"]),
    "lanes_2_left.pl": (2, _left_lane_pair, lambda s: s["left_lane"]),
    "three_lane.pl": (3, _three_lane, _three_lane_decides),
}


@pytest.fixture(scope="module")
def policies() -> dict[str, Policy]:
    return {name: solve(RULES_DIR / name, epsilon=TIGHT) for name in MODELS}


@pytest.mark.parametrize("name", MODELS)
def test_the_vocabulary_beside_it_defines_every_word(name: str, policies: dict[str, Policy]) -> None:
    rules = RULES_DIR / name
    vocabulary = voc.for_rules(rules)
    assert vocabulary.source == rules.with_suffix(".toml")
    voc.check_rules(vocabulary, rules, policies[name].fluents, policies[name].actions)
    voc.check_road(vocabulary, MODELS[name][0])


@pytest.mark.parametrize("name", MODELS)
def test_the_policy_is_the_one_its_comments_give(name: str, policies: dict[str, Policy]) -> None:
    _, intended, decides = MODELS[name]
    rows = [r for r in policies[name].rows() if decides(r["state"])]
    assert rows
    wrong = [(r["state"], r["action"]) for r in rows if r["action"] != intended(r["state"])]
    assert wrong == []


def test_the_three_lane_model_uses_every_action(policies: dict[str, Policy]) -> None:
    used = {r["action"] for r in policies["three_lane.pl"].rows() if _three_lane_decides(r["state"])}
    assert used == set(policies["three_lane.pl"].actions)


@pytest.mark.parametrize("name", ["lanes_2.pl", "lanes_2_left.pl"])
def test_the_lane_named_pair_matches_mdpproblog(name: str, policies: dict[str, Policy]) -> None:
    """Solved by mdpproblog's own value iteration: the same values and the same policy in all 32 states."""
    compare(policies[name], (RULES_DIR / name).read_text(), 0.9)


@pytest.mark.slow
def test_the_three_lane_model_matches_mdpproblog(policies: dict[str, Policy]) -> None:
    """mdpproblog's transition and reward in every (state, action) of the 10-fluent model, and its Bellman backup.

    mdpproblog's ValueIteration enumerates all 2^10 successor states of every
    (state, action) in every sweep, about 5 minutes here, so the test takes
    its model (``MDP.transition``, ``MDP.reward``: the reference semantics)
    and checks that ego-sim's V* is its fixed point and ego-sim's policy its
    greedy policy. (The full ValueIteration run agrees too; see the note of issue 8.)
    """
    policy = policies["three_lane.pl"]
    mdp = mdpproblog_mdp.MDP((RULES_DIR / "three_lane.pl").read_text())
    fluents = list(policy.fluents)
    n = len(fluents)
    # successor-state bits: state k has fluent i true iff bit i of k is set (Policy's layout).
    bits = ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(bool)
    terms = {f: mdpproblog_fluent(mdp, f) for f in fluents}
    actions = {str(t): t for t in mdp.actions()}
    for k in range(2**n):
        state = {terms[f]: int(policy.states[k, i]) for i, f in enumerate(fluents)}
        q = []
        for name in policy.actions:
            action = {t: int(str(t) == name) for t in actions.values()}
            marginal = dict((str(t), p) for t, p in mdp.transition(state, action))
            p_true = np.array([marginal[f"{f}(1)"] for f in fluents])
            successor = np.where(bits, p_true, 1.0 - p_true).prod(axis=1)
            q.append(mdp.reward(state, action) + 0.9 * float(successor @ policy.values))
        assert np.array(q) == pytest.approx(policy.q[k], abs=1e-6)
        assert policy.actions[int(np.argmax(q))] == policy.actions[int(policy.choice[k])]


def test_a_state_missing_a_fluent_or_naming_another_is_refused(policies: dict[str, Policy]) -> None:
    policy = next(iter(policies.values()))
    full = dict.fromkeys(policy.fluents, True)
    assert policy.index(full) == (1 << len(policy.fluents)) - 1
    first = policy.fluents[0]
    with pytest.raises(ValueError, match=f"missing \\['{first}'\\]"):
        policy.index({k: v for k, v in full.items() if k != first})
    with pytest.raises(ValueError, match="unknown \\['free_nowhere'\\]"):
        policy.index({**full, "free_nowhere": False})


def test_every_state_gets_its_row_s_action_also_from_a_pickled_policy(policies: dict[str, Policy]) -> None:
    """A campaign's workers get the policy pickled; the action of each state is its row's, either way."""
    for policy in policies.values():
        for p in (policy, pickle.loads(pickle.dumps(policy))):
            for k, row in enumerate(policy.rows()):
                assert p.index(row["state"]) == k
                assert p.action(row["state"]) == row["action"] == policy.actions[int(policy.choice[k])]
