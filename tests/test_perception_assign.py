"""Min-cost matching (the linear assignment problem) against brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ego_sim.perception.assign import min_cost_matching


@pytest.mark.parametrize("shape", [(1, 1), (1, 4), (4, 1), (3, 3), (2, 5), (5, 2), (6, 6)])
def test_min_cost_matching_is_the_cheapest_matching(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for _ in range(50):
        cost = rng.random(shape) * 20.0
        got = min_cost_matching(cost)
        n, m = shape
        assert len(got) == min(n, m)
        assert [r for r, _ in got] == sorted({r for r, _ in got})
        assert len({c for _, c in got}) == len(got)
        if n <= m:
            best = min(sum(cost[r, c] for r, c in enumerate(cols)) for cols in itertools.permutations(range(m), n))
        else:
            best = min(sum(cost[r, c] for c, r in enumerate(rows)) for rows in itertools.permutations(range(n), m))
        assert sum(cost[r, c] for r, c in got) == pytest.approx(best, rel=1e-12)


def test_min_cost_matching_prefers_the_cheap_pairs_not_the_first() -> None:
    # Greedy by row would give row 0 column 0 (cost 1) and row 1 column 1 (cost 10): total 11.
    cost = np.array([[1.0, 2.0], [2.0, 10.0]])
    assert min_cost_matching(cost) == [(0, 1), (1, 0)]


def test_min_cost_matching_takes_rows_as_lists_and_the_first_of_tied_minima() -> None:
    cost = [[3.0, 1.0, 1.0, 2.0]]
    assert min_cost_matching(cost) == min_cost_matching(np.array(cost)) == [(0, 1)]
    assert min_cost_matching(np.array(cost).T) == [(1, 0)]
    assert min_cost_matching([[4.0, 1.0], [2.0, 5.0]]) == [(0, 1), (1, 0)]
    assert min_cost_matching(np.zeros((0, 3))) == min_cost_matching(np.zeros((3, 0))) == []
