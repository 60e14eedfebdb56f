"""The one place intervals come from: Wilson for shares, the score interval for per-distance rates."""

from __future__ import annotations

import math
from statistics import NormalDist

import pytest
from scipy.stats import binomtest

from ego_sim.report.stats import Z95, Share, poisson_score, wilson


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        (0, 10, 0.0, 0.2775),  # 0 failures in 10: the upper bound is about 3/n (z²/n = 0.38 before shrinking)
        (5, 10, 0.2366, 0.7634),
        (10, 10, 0.7225, 1.0),
        (148, 160, 0.8735, 0.9566),  # the paper's slow band, 92.5 % correct
    ],
)
def test_wilson_matches_the_published_values(k: int, n: int, low: float, high: float) -> None:
    assert wilson(k, n) == pytest.approx((low, high), abs=5e-5)


@pytest.mark.parametrize(("k", "n"), [(0, 1), (1, 1), (0, 160), (4, 160), (7, 160), (141, 160), (159, 160), (3, 7)])
def test_wilson_agrees_with_scipy(k: int, n: int) -> None:
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilson_edges_and_bad_input() -> None:
    assert wilson(0, 0) == (0.0, 1.0)
    assert wilson(0, 5)[0] == 0.0
    assert wilson(5, 5)[1] == 1.0
    assert NormalDist().inv_cdf(0.975) == pytest.approx(Z95, abs=1e-15)
    narrow, wide = wilson(5, 10, z=1.0), wilson(5, 10)
    assert wide[0] < narrow[0] < 0.5 < narrow[1] < wide[1]
    for k, n in ((-1, 3), (4, 3), (0, -1)):
        with pytest.raises(ValueError, match="0 <= k <= n"):
            wilson(k, n)


def test_poisson_score_bounds_solve_the_score_equation() -> None:
    # 0 crashes over 2 x 100 km: the upper bound is z² events over the exposure.
    assert poisson_score(0, 2.0) == pytest.approx((0.0, Z95**2 / 2.0))
    low, high = poisson_score(4, 3.0)
    for rate in (low, high):
        mu = rate * 3.0
        assert abs(4 - mu) / math.sqrt(mu) == pytest.approx(Z95)
    assert low < 4 / 3.0 < high
    with pytest.raises(ValueError, match="exposure > 0"):
        poisson_score(1, 0.0)


def test_share_formats_rate_and_interval() -> None:
    assert Share(148, 160).percent() == "92.5% [87.3–95.7]"
    assert Share(0, 10).percent() == "0.0% [0.0–27.8]"
    assert Share(0, 0).percent() == "–"
    assert Share(0, 0).rate is None
