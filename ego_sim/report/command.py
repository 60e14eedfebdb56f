"""``ego-sim report DIR``: rewrite a campaign folder's exports, tables and report.html from its store."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "dir",
        type=Path,
        metavar="DIR",
        help="a campaign's output folder (its campaign.sqlite, or an earlier version's episodes.csv)",
    )


def main(args: argparse.Namespace) -> int:
    from ego_sim.campaign.store import FolderLock
    from ego_sim.report.build import build_report

    # Not while a campaign writes the folder (a folder no campaign of this version wrote has no lock file).
    with FolderLock(args.dir, "ego-sim report", create=False):
        built = build_report(args.dir)
    if built.summary:
        print(built.summary)
    print(f"report: {built.report}")
    return 0
