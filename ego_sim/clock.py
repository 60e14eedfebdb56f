"""When something periodic is due in the step loop: a sensor frame or a policy decision.

The loop's clock is ``k * step_length_s`` and due times are sums of periods, both
in binary floating point, where 0.05 s and 0.1 s are not exact: a frame due at
0.3 s must fire at the step whose time reads 0.30000000000000004 and also at one
that reads 0.29999999999999993. :class:`Rate` compares with that much slack.
"""

from __future__ import annotations

from dataclasses import dataclass

TIME_TOLERANCE_S = 1e-9
"""Slack when comparing a step's time with a due time [s]: far below any step, far above rounding."""


@dataclass(slots=True)
class Rate:
    """Due at ``next_s``, then every ``1 / rate_hz`` seconds after it.

    Attributes:
        rate_hz: how often [Hz].
        next_s: the next due time [s]; it advances by one period each time :meth:`due` says yes.
    """

    rate_hz: float
    next_s: float = 0.0

    def due(self, time_s: float) -> bool:
        """True, and the next due time moves one period on, when ``time_s`` [s] has reached it."""
        if time_s + TIME_TOLERANCE_S < self.next_s:
            return False
        self.next_s += 1.0 / self.rate_hz
        return True
