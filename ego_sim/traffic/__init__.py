"""SUMO's side of the co-simulation: the road net and the traffic bridge.

The only package of ego_sim that imports ``libsumo`` or ``sumolib`` (and only
in :mod:`ego_sim.traffic.sim` and :mod:`ego_sim.traffic.net`). Importing this
package imports neither: ``Traffic``, ``ensure_net`` and ``read_road`` are
loaded on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ego_sim.traffic.net import ensure_net, read_road
    from ego_sim.traffic.sim import Traffic

__all__ = ["Traffic", "ensure_net", "read_road"]


def __getattr__(name: str) -> Any:
    if name == "Traffic":
        from ego_sim.traffic.sim import Traffic

        return Traffic
    if name in ("ensure_net", "read_road"):
        from ego_sim.traffic import net

        return getattr(net, name)
    raise AttributeError(f"module 'ego_sim.traffic' has no attribute {name!r}")
