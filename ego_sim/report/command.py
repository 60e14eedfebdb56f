"""``ego-sim report DIR``: rewrite a campaign folder's tables and report.html from its files."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, metavar="DIR", help="a campaign's output folder (holds episodes.csv)")


def main(args: argparse.Namespace) -> int:
    from ego_sim.report.build import build_report

    built = build_report(args.dir)
    if built.summary:
        print(built.summary)
    print(f"report: {built.report}")
    return 0
