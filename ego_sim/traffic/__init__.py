"""SUMO's side of the co-simulation: the road net and the traffic bridge.

The only package of ego_sim that imports ``libsumo`` or ``sumolib``. Its parts,
each importing only those before it:

* :mod:`~ego_sim.traffic.conventions`: SUMO's names, mode bits, angle and
  front-bumper conventions (pure);
* :mod:`~ego_sim.traffic.flows`: the what-if traffic planner (pure: where the
  filling cars go, how fast they may start, when inflow cars come);
* :mod:`~ego_sim.traffic.net`: building and reading the road (sumolib);
* :mod:`~ego_sim.traffic.cars`: inserting and commanding SUMO's cars;
* :mod:`~ego_sim.traffic.twin`: the ego car's twin and its shadow;
* :mod:`~ego_sim.traffic.replay`: the output directory and its replay;
* :mod:`~ego_sim.traffic.ssm`: SUMO's SSM device on the twin and its output
  (pure: options and the reader);
* :mod:`~ego_sim.traffic.sim`: :class:`Traffic`, one SUMO run (start, step,
  subscriptions, vehicle states, collisions, close), composed of the above.

Importing this package imports none of them: ``Traffic``, ``ensure_net`` and
``read_road`` are loaded on first use.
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
