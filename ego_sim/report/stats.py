"""Confidence intervals for every rate the tables, the report and the CLI summary print.

One place, so a rate means the same thing everywhere:

* a share of episodes (correct, crashed, decisions agreeing, ...): :func:`wilson`,
  the Wilson score interval of a binomial proportion;
* a count per distance (crashes per 100 km): :func:`poisson_score`, the same score
  construction for a Poisson count over an exposure.

With 0 failures in n runs the Wilson upper bound is about z²/n (3.84/n at 95 %), the
"rule of three" researchers quote; the normal-approximation interval would say 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Z95 = 1.959963984540054
"""The standard normal's 97.5 % quantile: two-sided 95 % intervals (``NormalDist().inv_cdf(0.975)``)."""


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` of the proportion ``k / n``.

    ``k`` successes in ``n`` trials; ``z`` the normal quantile (95 %: :data:`Z95`).
    ``n == 0`` gives ``(0, 1)``: nothing is known.

    Raises:
        ValueError: ``k`` outside ``0..n`` or a negative ``n``.
    """
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"wilson needs 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # At k = 0 and k = n the bound is exactly 0 or 1; the formula leaves a rounding error.
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return low, high


def poisson_score(k: int, exposure: float, z: float = Z95) -> tuple[float, float]:
    """The score interval ``(low, high)`` of a Poisson rate: ``k`` events over ``exposure`` units.

    The bounds are the rates λ at which ``|k - λ·exposure| / sqrt(λ·exposure) = z``, the same
    construction as Wilson's for a proportion; in units of 1/``exposure``'s unit
    (crashes over 3.2 [100 km] -> crashes per 100 km).

    Raises:
        ValueError: a negative ``k`` or a non-positive ``exposure``.
    """
    if k < 0 or not exposure > 0:
        raise ValueError(f"poisson_score needs k >= 0 and exposure > 0, got k={k}, exposure={exposure}")
    z2 = z * z
    centre = k + z2 / 2
    half = z * math.sqrt(k + z2 / 4)
    return (0.0 if k == 0 else (centre - half) / exposure), (centre + half) / exposure


@dataclass(frozen=True, slots=True)
class Share:
    """``k`` of ``n`` with its Wilson 95 % interval, for tables and text."""

    k: int
    n: int

    @property
    def rate(self) -> float | None:
        return self.k / self.n if self.n else None

    @property
    def interval(self) -> tuple[float, float] | None:
        return wilson(self.k, self.n) if self.n else None

    def percent(self, digits: int = 1) -> str:
        """``"92.5% [87.3–95.7]"``; ``"–"`` without trials."""
        if not self.n or self.rate is None or self.interval is None:
            return "–"
        low, high = self.interval
        return f"{100 * self.rate:.{digits}f}% [{100 * low:.{digits}f}–{100 * high:.{digits}f}]"
