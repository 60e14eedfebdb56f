"""``ego-sim net``: rebuild ``sumo_net/road.net.xml`` from its plain-XML sources with netconvert."""

from __future__ import annotations

import argparse

from ego_sim import paths
from ego_sim.traffic.net import ensure_net, is_stale, read_road


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--force", action="store_true", help="rebuild even when road.net.xml is newer than all its sources"
    )


def main(args: argparse.Namespace) -> int:
    net_dir = paths.SUMO_NET_DIR
    rebuild = bool(args.force) or is_stale(net_dir)
    path = ensure_net(force=rebuild, net_dir=net_dir)
    road = read_road(path)
    lanes = ", ".join(f"{y:g}" for y in road.lane_center_y_m)
    print(f"wrote {path}" if rebuild else f"{path} is up to date (newer than its sources; --force rebuilds it)")
    print(
        f"edge {road.edge_id!r}: x {road.x_start_m:g}..{road.x_end_m:g} m ({road.length_m:g} m), "
        f"{road.n_lanes} lanes {road.lane_width_m:g} m wide, lane centres y = {lanes} m"
    )
    return 0
