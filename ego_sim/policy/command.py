"""``ego-sim policy``: solve an MDP-ProbLog program and print its policy with the Q-table.

Formats:

* ``table`` (default): the paper's Table 1 layout, one row per state, a
  column per fluent (``free_`` dropped from the name; T = holds, i.e. free,
  F = not), the action, V and the Q-value of every action.
* ``markdown``: the same table in Markdown.
* ``json``: ``{"fluents": [...], "actions": [...], "gamma": G, "iterations": K,
  "policy": [{"state": {...}, "action": ..., "value": V, "q": {...}}, ...]}``.
* ``csv``: one row per state: a ``true``/``false`` column per fluent, then
  ``action``, ``value`` and ``q_<action>`` columns.

Numbers in json and csv are rounded to 9 decimals, the order of the default
tolerance; the tables show 3.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import sandbox
from ego_sim.policy.model import Policy

FORMATS = ("table", "csv", "json", "markdown")
_DECIMALS = 9


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ego_sim.policy import DEFAULT_EPSILON, DEFAULT_GAMMA

    parser.add_argument(
        "rules",
        nargs="?",
        type=Path,
        default=DEFAULT_RULES,
        metavar="FILE",
        help="MDP-ProbLog program",
    )
    parser.add_argument("--gamma", type=float, default=DEFAULT_GAMMA, help="discount factor in [0, 1)")
    parser.add_argument(
        "--epsilon",
        type=float,
        default=DEFAULT_EPSILON,
        help="the policy is epsilon-optimal; value iteration stops accordingly",
    )
    parser.add_argument("--format", choices=FORMATS, default="table", help="output format")
    parser.add_argument(
        "--allow-unsafe-rules",
        action="store_true",
        help="let the rules file load other files or Python modules and use ProbLog's I/O built-ins",
    )
    parser.add_argument(
        "--vocabulary",
        type=Path,
        default=None,
        metavar="FILE",
        help="what the fluents and actions mean in the simulator (default: X.toml beside X.pl, else the paper's)",
    )
    sandbox.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    from ego_sim import vocabulary
    from ego_sim.errors import UserError
    from ego_sim.policy import check_executable, solve

    policy = solve(
        args.rules,
        gamma=args.gamma,
        epsilon=args.epsilon,
        allow_unsafe=args.allow_unsafe_rules,
        limits=sandbox.from_args(args),
    )
    words = vocabulary.for_rules(args.rules, args.vocabulary)  # a bad vocabulary file is refused
    try:  # a policy may be solved and studied whatever its words mean; driving by it is refused
        check_executable(policy.actions, words.action_names(), where=args.rules)
        vocabulary.check_rules(words, args.rules, policy.fluents, policy.actions)
    except UserError as exc:
        print(f"ego-sim policy: warning: {exc.one_line()}; ego-sim run and campaign refuse it", file=sys.stderr)
    sys.stdout.write(render(policy, args.format))
    return 0


def render(policy: Policy, fmt: str) -> str:
    """The policy as text in one of FORMATS."""
    if fmt == "json":
        return to_json(policy)
    if fmt == "csv":
        return to_csv(policy)
    if fmt == "markdown":
        return to_markdown(policy)
    return to_table(policy)


def column_name(fluent: str) -> str:
    """``free_NW`` -> ``NW``: Table 1 heads its columns by region."""
    return fluent.removeprefix("free_") or fluent


def _cells(policy: Policy) -> tuple[list[str], list[list[str]]]:
    header = [column_name(f) for f in policy.fluents] + ["action", "value"] + [f"Q({a})" for a in policy.actions]
    body = []
    for row in policy.rows():
        cells = ["T" if row["state"][f] else "F" for f in policy.fluents]
        cells += [row["action"], f"{row['value']:.3f}"] + [f"{row['q'][a]:.3f}" for a in policy.actions]
        body.append(cells)
    return header, body


def to_table(policy: Policy) -> str:
    header, body = _cells(policy)
    n = len(policy.fluents)
    widths = [max(len(r[c]) for r in [header, *body]) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        parts = [
            cell.ljust(w) if c <= n else cell.rjust(w) for c, (cell, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "  ".join(parts).rstrip()

    title = f"policy (gamma = {policy.gamma:g}, epsilon = {policy.epsilon:g}, {policy.iterations} iterations)"
    legend = "T = the fluent holds (region free), F = it does not"
    return "\n".join([title, legend, "", line(header), *(line(r) for r in body)]) + "\n"


def to_markdown(policy: Policy) -> str:
    header, body = _cells(policy)
    n = len(policy.fluents)
    align = [":-:"] * n + [":--"] + ["--:"] * (len(header) - n - 1)
    rows = [header, align, *body]
    return "\n".join("| " + " | ".join(r) + " |" for r in rows) + "\n"


def to_json(policy: Policy) -> str:
    document = {
        "fluents": list(policy.fluents),
        "actions": list(policy.actions),
        "gamma": policy.gamma,
        "iterations": policy.iterations,
        "policy": [
            {
                "state": row["state"],
                "action": row["action"],
                "value": round(row["value"], _DECIMALS),
                "q": {a: round(v, _DECIMALS) for a, v in row["q"].items()},
            }
            for row in policy.rows()
        ],
    }
    return json.dumps(document, indent=2) + "\n"


def to_csv(policy: Policy) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*policy.fluents, "action", "value", *(f"q_{a}" for a in policy.actions)])
    for row in policy.rows():
        writer.writerow(
            [
                *("true" if row["state"][f] else "false" for f in policy.fluents),
                row["action"],
                repr(round(row["value"], _DECIMALS)),
                *(repr(round(row["q"][a], _DECIMALS)) for a in policy.actions),
            ]
        )
    return out.getvalue()
