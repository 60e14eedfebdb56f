"""The ``ego-sim`` command. Thin: it parses arguments and calls one module per subcommand.

Each subcommand lives beside the code it drives, as a module with
``add_arguments(parser)`` and ``main(args) -> int``; this file only lists them.
A :class:`~ego_sim.errors.UserError` becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from ego_sim.errors import UserError

# name -> (module, one-line help). build_parser imports each module to add its arguments.
COMMANDS: dict[str, tuple[str, str]] = {
    "policy": ("ego_sim.policy.command", "solve an MDP-ProbLog program and print its policy (the paper's Table 1)"),
    "net": ("ego_sim.traffic.command", "rebuild sumo_net/road.net.xml from its plain-XML sources with netconvert"),
    "run": ("ego_sim.run_command", "play one scenario: SUMO traffic, MuJoCo ego car, logic-MDP behaviors"),
    "campaign": ("ego_sim.campaign.command", "run a Monte Carlo campaign from a TOML spec into CSV and HTML reports"),
    "report": ("ego_sim.report.command", "rewrite a campaign's report.html from its CSV files"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's own usage errors: one line, exit 2
        self.exit(2, f"{self.prog}: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ego-sim", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(importlib.import_module(args._module).main(args) or 0)
    except UserError as exc:
        print(f"ego-sim {args.command}: {exc.one_line()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ego-sim {args.command}: interrupted", file=sys.stderr)
        return 130
