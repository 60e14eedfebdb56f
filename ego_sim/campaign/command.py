"""``ego-sim campaign [SPEC] [--workers N] [--out DIR] [--resume] [--executor local|dask] [--scheduler ADDRESS]``."""

from __future__ import annotations

import argparse
import csv
import logging
import os
import signal
import sys
from pathlib import Path
from types import FrameType

from ego_sim.paths import CAMPAIGNS_DIR, REPORTS_DIR
from ego_sim.policy import sandbox

log = logging.getLogger(__name__)

EXIT_EPISODES_FAILED = 1
"""Exit status of a campaign that wrote everything but in which episodes failed (a user error is 2, Ctrl-C 130)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "spec",
        nargs="?",
        type=Path,
        default=CAMPAIGNS_DIR / "paper.toml",
        metavar="FILE",
        help="campaign spec (TOML)",
    )
    parser.add_argument("--workers", type=int, default=None, metavar="N", help="worker processes (unset: one per core)")
    parser.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="output folder (unset: reports/<spec name>/)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the campaign in --out DIR: run only the episodes missing from it (same spec, rules, road)",
    )
    parser.add_argument("--retry-failed", action="store_true", help="with --resume, also rerun failed episodes")
    parser.add_argument("--overwrite", action="store_true", help="start --out DIR afresh (its episodes are deleted)")
    parser.add_argument("--executor", choices=("local", "dask"), default="local", help="where episodes run")
    parser.add_argument(
        "--scheduler", default=None, metavar="ADDRESS", help="Dask scheduler address (unset: a local cluster)"
    )
    sandbox.add_arguments(parser)


def _cores() -> int:
    """Cores this process may run on (a container or taskset may allow fewer than the machine has)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _failed_in(episodes_csv: Path) -> int:
    """How many rows of a campaign's ``episodes.csv`` have ``status`` failed."""
    try:
        with episodes_csv.open(newline="", encoding="utf-8") as f:
            return sum(1 for row in csv.DictReader(f) if row.get("status") != "ok")
    except OSError:
        return 0


def _workers(requested: int | None, episodes: int) -> int:
    """Worker processes for a campaign of ``episodes``: no more than it has episodes; a warning above the cores."""
    cores = _cores()
    if requested is None:
        return min(cores, episodes)
    workers = min(requested, episodes) if requested >= 1 else requested  # below 1: the executor refuses it
    if workers > cores:
        log.warning(
            "--workers %d starts %d worker processes on %d core%s; they share them, and every episode runs slower",
            requested,
            workers,
            cores,
            "s" if cores > 1 else "",
        )
    return workers


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def main(args: argparse.Namespace) -> int:
    from ego_sim.campaign.executors import make_executor
    from ego_sim.campaign.runner import run_campaign
    from ego_sim.campaign.spec import load_spec
    from ego_sim.errors import UserError

    if args.retry_failed and not args.resume:
        raise UserError("--retry-failed needs --resume", where="--retry-failed")
    limits = sandbox.from_args(args)
    spec = load_spec(args.spec)
    out = args.out if args.out is not None else REPORTS_DIR / spec.name
    workers = _workers(args.workers, spec.n_episodes)
    executor = make_executor(
        args.executor, workers=workers, scheduler=args.scheduler, episode_timeout_s=spec.episode_timeout_s
    )
    # A plain `kill` stops the campaign like Ctrl-C: workers are ended, finished rows stay on disk.
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        outcome = run_campaign(
            spec,
            out,
            executor,
            resume=args.resume,
            retry_failed=args.retry_failed,
            overwrite=args.overwrite,
            limits=limits,
        )
    except KeyboardInterrupt:
        print(
            f"ego-sim campaign: interrupted; finished episodes are in {out / 'episodes.csv'} "
            f"(continue with: ego-sim campaign {args.spec} --out {out} --resume)",
            file=sys.stderr,
        )
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(outcome.summary)
    stats = outcome.stats
    print(
        f"{stats.ran} episodes run ({stats.failed} failed), {stats.skipped} already done, "
        f"in {stats.wall_time_s:.1f} s on {executor.workers} {executor.name} workers"
    )
    print(f"report: {outcome.report}")
    failed = _failed_in(out / "episodes.csv")  # this run's, and earlier ones a --resume left alone
    if failed:  # everything is written; the status says that not every episode ran
        print(
            f"ego-sim campaign: {failed} episode{'s' if failed > 1 else ''} failed (their reasons are in the "
            f"error column of {out / 'episodes.csv'}; rerun them with --resume --retry-failed)",
            file=sys.stderr,
        )
        return EXIT_EPISODES_FAILED
    return 0
