"""The ``ego-sim`` command: its parser, its help texts and logging; each subcommand lives in its own module."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from ego_sim import __version__
from ego_sim.errors import UserError
from ego_sim.spec import ALL_CONFIGS

# The ``ego-sim`` command is thin: it parses arguments and calls one module per subcommand.
# Each subcommand lives beside the code it drives, as a module with ``add_arguments(parser)`` and
# ``main(args) -> int``; this file only lists them. A UserError becomes one line on stderr, exit 2.
COMMANDS: dict[str, tuple[str, str]] = {
    "policy": ("ego_sim.policy.command", "solve an MDP-ProbLog program and print its policy (the paper's Table 1)"),
    "net": ("ego_sim.traffic.command", "rebuild sumo_net/road.net.xml from its plain-XML sources with netconvert"),
    "run": ("ego_sim.run_command", "play one scenario or density episode: SUMO traffic, MuJoCo ego, logic-MDP policy"),
    "campaign": ("ego_sim.campaign.command", "run a Monte Carlo campaign from a TOML spec into CSV and HTML reports"),
    "report": ("ego_sim.report.command", "rewrite a campaign's report.html from its CSV files"),
}

DESCRIPTION = """\
Does a logic-MDP driving policy pick the right manoeuvre in traffic, and does it crash?

ego-sim solves a driving policy from an MDP-ProbLog rules file (ego-sim policy), lets it drive
a car with a camera and a lidar among SUMO traffic in one of 16 scenarios (ego-sim run), and
measures over hundreds of episodes how often it chooses right and how often it crashes, into
CSV tables and a self-contained HTML report (ego-sim campaign)."""

_CODES = "\n".join("  " + "  ".join(ALL_CONFIGS[i : i + 8]) for i in range(0, len(ALL_CONFIGS), 8))
SCENARIOS_EPILOG = (
    f"scenario codes (--config): one letter per region N, NW, SW, W around the ego, T free, F occupied:\n{_CODES}"
)

EXAMPLES: dict[str, str] = {
    "policy": "  ego-sim policy\n  ego-sim policy rules/driving.pl --gamma 0.95 --format csv > policy.csv",
    "net": "  ego-sim net\n  ego-sim net --force",
    "run": (
        "  ego-sim run --config FTFT\n"
        "  ego-sim run --config TTTF --band fast --seed 3 --video out/ttft.mp4 --trace out/trace.csv\n"
        "  ego-sim run --config FTFT --perception ground_truth --json\n"
        "  ego-sim run --density 30 --band fast --duration 60 --sumo-output out/sumo"
    ),
    "campaign": (
        "  ego-sim campaign campaigns/smoke.toml --out /tmp/smoke\n"
        "  ego-sim campaign campaigns/paper.toml --workers 8\n"
        "  ego-sim campaign campaigns/paper.toml --out reports/paper --resume --retry-failed\n"
        "  ego-sim campaign campaigns/density.toml --executor dask --scheduler tcp://head:8786"
    ),
    "report": "  ego-sim report reports/paper",
}
"""What ``--help`` of each subcommand shows under "examples"."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help (not None and not a flag's False), the epilogs' lines as written."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or "%(default)" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's own usage errors: one line, exit 2
        self.exit(2, f"{self.prog}: {message} (see '{self.prog} --help')\n")


def _common() -> _Parser:
    """The options every subcommand has: verbosity and a log file."""
    common = _Parser(add_help=False)
    group = common.add_argument_group("logging")
    group.add_argument(
        "-v", "--verbose", action="count", default=0,
        help="say more on stderr: -v what each step does and SUMO's warnings, -vv debugging detail",
    )  # fmt: skip
    group.add_argument(
        "--log-file", type=Path, metavar="FILE", help="also write every log message (debugging detail) to FILE"
    )
    return common


def build_parser() -> argparse.ArgumentParser:
    epilog = "run 'ego-sim COMMAND --help' for a command's options and examples\n\n" + SCENARIOS_EPILOG
    parser = _Parser(prog="ego-sim", description=DESCRIPTION, epilog=epilog, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    common = _common()
    for name, (module, help_text) in COMMANDS.items():
        examples = f"examples:\n{EXAMPLES[name]}"
        if name in ("policy", "run", "campaign"):
            examples += "\n\n" + SCENARIOS_EPILOG
        p = sub.add_parser(
            name, help=help_text, description=help_text, epilog=examples, formatter_class=HelpFormatter,
            parents=[common],
        )  # fmt: skip
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    return parser


class _OneLine(logging.Formatter):
    """``ego-sim run: warning: ...``, as the command's other messages read."""

    def __init__(self, command: str) -> None:
        super().__init__()
        self.prefix = f"ego-sim {command}".strip()

    def format(self, record: logging.LogRecord) -> str:
        return f"{self.prefix}: {record.levelname.lower()}: {record.getMessage()}"


def setup_logging(verbose: int, log_file: Path | None, command: str = "") -> None:
    """Stdlib logging for the ``ego_sim`` loggers: stderr at WARNING, INFO (-v) or DEBUG (-vv); ``log_file``
    gets everything at DEBUG. SUMO's own warnings are shown from INFO on (``ego_sim.traffic``)."""
    root = logging.getLogger("ego_sim")
    for handler in list(root.handlers):  # a second main() in one process (tests) starts afresh
        root.removeHandler(handler)
        handler.close()
    level = logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG
    stderr = logging.StreamHandler(sys.stderr)
    stderr.setLevel(level)
    stderr.setFormatter(_OneLine(command))
    handlers: list[logging.Handler] = [stderr]
    if log_file is not None:
        try:
            log_file.parent.mkdir(parents=True, exist_ok=True)
            to_file = logging.FileHandler(log_file, encoding="utf-8")
        except OSError as exc:
            raise UserError(f"cannot write the log file: {exc.strerror or exc}", where="--log-file") from None
        to_file.setLevel(logging.DEBUG)
        to_file.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s: %(message)s"))
        handlers.append(to_file)
    for handler in handlers:
        root.addHandler(handler)
    root.setLevel(min(h.level for h in handlers))
    root.propagate = False
    # SUMO writes its warnings to stderr itself: they follow the verbosity, not the log file. Campaign
    # workers are other processes: they read the verbosity from the environment they inherit.
    os.environ[VERBOSE_ENV] = str(max(verbose, 0))
    sumo_warnings_follow(verbose)


VERBOSE_ENV = "EGO_SIM_VERBOSE"
"""The environment variable a campaign's worker processes read ``-v`` from (a count)."""


def sumo_warnings_follow(verbose: int | None = None) -> None:
    """Let SUMO print its warnings from ``-v`` on (``verbose``; None: read :data:`VERBOSE_ENV`)."""
    if verbose is None:
        try:
            verbose = int(os.environ.get(VERBOSE_ENV, "0"))
        except ValueError:
            verbose = 0
    logging.getLogger("ego_sim.traffic.sumo").setLevel(logging.INFO if verbose >= 1 else logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        setup_logging(args.verbose, args.log_file, args.command)
        return int(importlib.import_module(args._module).main(args) or 0)
    except UserError as exc:
        print(f"ego-sim {args.command}: {exc.one_line()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ego-sim {args.command}: interrupted", file=sys.stderr)
        return 130
