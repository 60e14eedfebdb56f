"""``ego-sim net``: rebuild the road nets (two and three lanes) in ``sumo_net/`` from their plain-XML sources."""

from __future__ import annotations

import argparse

from ego_sim import paths
from ego_sim.traffic.net import LANE_COUNTS, ensure_net, is_stale, read_road


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true", help="rebuild even when a net is newer than all its sources")


def main(args: argparse.Namespace) -> int:
    net_dir = paths.SUMO_NET_DIR
    for n_lanes in LANE_COUNTS:
        rebuild = bool(args.force) or is_stale(net_dir, n_lanes)
        path = ensure_net(force=rebuild, net_dir=net_dir, lanes=n_lanes)
        road = read_road(path)
        lanes = ", ".join(f"{y:g}" for y in road.lane_center_y_m)
        print(f"wrote {path}" if rebuild else f"{path} is up to date (newer than its sources; --force rebuilds it)")
        print(
            f"edge {road.edge_id!r}: x {road.x_start_m:g}..{road.x_end_m:g} m ({road.length_m:g} m), "
            f"{road.n_lanes} lanes {road.lane_width_m:g} m wide, lane centres y = {lanes} m"
        )
    return 0
