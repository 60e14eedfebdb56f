"""Build a campaign folder's tables and ``report.html`` from its files alone.

Reads ``episodes.csv`` (required), ``campaign.json`` and ``policy.json`` (optional);
writes the CSV tables and ``report.html``; returns the text printed at the end of a run.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ego_sim.errors import UserError
from ego_sim.report import compare, sweep
from ego_sim.report.html import render
from ego_sim.report.safety import safety_summary_text, write_safety_tables
from ego_sim.report.tables import (
    density_summary_text,
    paper_summary_text,
    read_csv,
    write_density_table,
    write_paper_tables,
)


@dataclass(frozen=True, slots=True)
class BuiltReport:
    """The files written and the summary text."""

    report: Path
    tables: tuple[Path, ...]
    summary: str


def _json(path: Path) -> dict[str, Any] | None:
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot read it: {exc}", where=path) from None
    if not isinstance(data, dict):
        raise UserError("is not a JSON object", where=path)
    return data


def build_report(out_dir: Path) -> BuiltReport:
    """Write the tables and ``out_dir/report.html`` from the CSV and JSON files in ``out_dir``."""
    episodes = out_dir / "episodes.csv"
    if not episodes.is_file():
        raise UserError("no episodes.csv here", where=out_dir, hint="pass the folder a campaign wrote (its --out)")
    rows = read_csv(episodes)
    campaign = _json(out_dir / "campaign.json") or {}
    policy = _json(out_dir / "policy.json")
    tables: list[Path] = []
    texts = []
    if any(r.get("kind") == "paper" for r in rows):
        tables += write_paper_tables(out_dir, rows)
        texts.append(paper_summary_text(rows))
    if any(r.get("kind") == "density" for r in rows):
        tables.append(write_density_table(out_dir, rows))
        texts.append(density_summary_text(rows))
    tables += sweep.write_sweep_tables(out_dir, rows, campaign)
    tables += write_safety_tables(out_dir, rows)
    texts.append(safety_summary_text(rows))
    if compare.has_policies(rows):
        tables += compare.write_comparison_tables(out_dir, rows)
        texts.append(compare.comparison_text(rows))
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        lines = [f"{len(failed)} episodes failed:"]
        lines += [f"  {r.get('episode_id', '?')}: {r.get('error', '')}" for r in failed[:10]]
        if len(failed) > 10:
            lines.append(f"  ... and {len(failed) - 10} more (see episodes.csv)")
        texts.append("\n".join(lines))
    report = out_dir / "report.html"
    tmp = report.with_name(report.name + ".tmp")
    tmp.write_text(render(rows, campaign, policy, folder=out_dir), encoding="utf-8")
    os.replace(tmp, report)
    return BuiltReport(report=report, tables=tuple(tables), summary="\n\n".join(t for t in texts if t))
