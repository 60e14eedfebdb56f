"""Tracks to measurements at the least total cost: the linear assignment problem."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ego_sim.types import FloatArray


def min_cost_matching(cost: FloatArray | Sequence[Sequence[float]]) -> list[tuple[int, int]]:
    """The (row, column) pairs, sorted by row, that match min(n, m) rows of the (n, m) ``cost``
    (an array, or its rows as lists) to distinct columns at the least total cost (the linear
    assignment problem; what SciPy's ``linear_sum_assignment`` solves).

    The Hungarian algorithm with potentials (Kuhn and Munkres; one shortest augmenting path
    per row, O(n^2 m)) on plain floats: a tracker matches a handful of tracks to a handful of
    centres, where this costs tens of microseconds and needs no SciPy import. Where two
    matchings tie exactly, which one is returned may differ from SciPy's. One row (or
    column): its first cheapest column, as the algorithm's one step finds it.
    """
    rows = cost.tolist() if isinstance(cost, np.ndarray) else cost
    if not rows or not rows[0]:
        return []
    transposed = len(rows) > len(rows[0])
    a = [list(col) for col in zip(*rows, strict=True)] if transposed else rows
    n, m = len(a), len(a[0])
    if n == 1:
        row = a[0]
        j = min(range(m), key=row.__getitem__)  # the first of equal minima
        return [(j, 0)] if transposed else [(0, j)]
    u = [0.0] * (n + 1)  # row potentials (1-based; index 0 is the virtual start)
    v = [0.0] * (m + 1)  # column potentials
    row_of = [0] * (m + 1)  # 1-based row matched to each column, 0 = free
    way = [0] * (m + 1)
    for i in range(1, n + 1):
        row_of[0] = i
        j0 = 0
        slack = [math.inf] * (m + 1)
        used = [False] * (m + 1)
        while True:  # grow the tree of tight edges from row i until it reaches a free column
            used[j0] = True
            i0 = row_of[j0]
            costs, ui0 = a[i0 - 1], u[i0]
            delta, j1 = math.inf, 0
            for j in range(1, m + 1):
                if not used[j]:
                    reduced = costs[j - 1] - ui0 - v[j]
                    if reduced < slack[j]:
                        slack[j], way[j] = reduced, j0
                    if slack[j] < delta:
                        delta, j1 = slack[j], j
            for j in range(m + 1):
                if used[j]:
                    u[row_of[j]] += delta
                    v[j] -= delta
                else:
                    slack[j] -= delta
            j0 = j1
            if row_of[j0] == 0:
                break
        while j0:  # flip the augmenting path
            j1 = way[j0]
            row_of[j0] = row_of[j1]
            j0 = j1
    pairs = [(row_of[j] - 1, j - 1) for j in range(1, m + 1) if row_of[j]]
    return sorted((c, r) for r, c in pairs) if transposed else sorted(pairs)
