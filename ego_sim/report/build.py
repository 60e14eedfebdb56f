"""Build a campaign folder's tables and ``report.html`` from what the folder holds.

Reads the folder's store (``campaign.sqlite``), or, in a folder written by an earlier
version, ``episodes.csv`` (required), ``campaign.json`` and ``policy.json`` (optional);
writes the CSV tables and ``report.html``; returns the text printed at the end of a run.
Everything is read and checked before the first file is written, and every file is written
whole (a temporary file, then a rename): bad input leaves the folder as it was.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ego_sim.campaign.csvfile import write_text_atomic
from ego_sim.campaign.store import FolderData, export_folder, read_folder
from ego_sim.errors import UserError
from ego_sim.report import compare, sweep
from ego_sim.report.density import density_summary_text, write_density_table
from ego_sim.report.html import render
from ego_sim.report.safety import safety_summary_text, write_safety_tables
from ego_sim.report.tables import (
    is_table_file,
    paper_figures,
    paper_summary_text,
    state_summary_text,
    write_paper_tables,
    write_state_table,
)


@dataclass(frozen=True, slots=True)
class BuiltReport:
    """The files written and the summary text."""

    report: Path
    tables: tuple[Path, ...]
    summary: str


def printable(text: str, *, newlines: bool = False) -> str:
    """``text`` safe to print on a terminal: control and format characters (an ANSI escape, ``\\r``,
    a bidi override) become Python escapes such as ``\\x1b``; with ``newlines``, ``\\n`` is kept."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() or (newlines and c == "\n") else ascii(c)[1:-1] for c in text)


def _record(data: FolderData, name: str, text: str | None) -> dict[str, Any] | None:
    if text is None:
        return None
    try:
        record = json.loads(text)
    except ValueError as exc:
        raise UserError(f"is not valid JSON: {exc}", where=data.where(name)) from None
    if not isinstance(record, dict):
        raise UserError("is not a JSON object", where=data.where(name))
    return record


def check_policy(policy: dict[str, Any] | None, where: str) -> dict[str, Any] | None:
    """Refuse a ``policy.json`` record whose shape the report's policy table cannot show."""
    if policy is None:
        return None
    for key in ("fluents", "actions"):
        names = policy.get(key)
        if names is not None and not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
            raise UserError(f"{key} must be a list of names, got {type(names).__name__}", where=where)
    rows = policy.get("rows", [])
    if not isinstance(rows, list):
        raise UserError(f"rows must be a list, got {type(rows).__name__}", where=where)
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise UserError(f"rows[{i}] must be an object, got {type(row).__name__}", where=where)
        for key in ("state", "q"):
            if key in row and not isinstance(row[key], dict):
                raise UserError(f"rows[{i}].{key} must be an object, got {type(row[key]).__name__}", where=where)
    return policy


def build_report(out_dir: Path, *, export: bool = True) -> BuiltReport:
    """Write the tables and ``out_dir/report.html`` from the folder's episodes and records.

    Args:
        out_dir: a campaign folder.
        export: also rewrite ``episodes.csv`` and the other exports from the store (a folder
            with one); the runner, which has just done so, passes False.
    """
    data = read_folder(out_dir)
    rows = data.rows
    campaign = _record(data, "campaign.json", data.campaign) or {}
    policy = check_policy(_record(data, "policy.json", data.policy), data.where("policy.json"))
    paper = paper_figures(rows) if any(r.get("kind") == "paper" for r in rows) else None
    page = render(rows, campaign, policy, folder=out_dir, paper=paper)
    texts = []
    if paper is not None:
        texts.append(paper_summary_text(rows, paper))
    if any(r.get("kind") == "density" for r in rows):
        texts.append(density_summary_text(rows))
    texts.append(safety_summary_text(rows))
    if compare.has_policies(rows):
        texts.append(compare.comparison_text(rows))
    if any(r.get("kind") == "state" for r in rows):
        texts.append(state_summary_text(rows))
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        lines = [f"{len(failed)} episodes failed:"]
        lines += [f"  {printable(r.get('episode_id', '?'))}: {printable(r.get('error', ''))}" for r in failed[:10]]
        if len(failed) > 10:
            lines.append(f"  ... and {len(failed) - 10} more (see episodes.csv)")
        texts.append("\n".join(lines))

    # Everything is read and checked: the writing starts.
    if data.stored and export:
        export_folder(out_dir)
    tables: list[Path] = []
    if paper is not None:
        tables += write_paper_tables(out_dir, rows, paper)
    if any(r.get("kind") == "density" for r in rows):
        tables.append(write_density_table(out_dir, rows))
    if any(r.get("kind") == "state" for r in rows):
        tables.append(write_state_table(out_dir, rows))
    tables += sweep.write_sweep_tables(out_dir, rows, campaign)
    tables += write_safety_tables(out_dir, rows)
    if compare.has_policies(rows):
        tables += compare.write_comparison_tables(out_dir, rows)
    for path in sorted(out_dir.glob("*.csv")):  # a table of what this folder held before --overwrite
        if path not in tables and is_table_file(path.name):
            path.unlink()
    report = out_dir / "report.html"
    write_text_atomic(report, page)
    summary = "\n\n".join(t for t in texts if t)
    return BuiltReport(report=report, tables=tuple(tables), summary=printable(summary, newlines=True))
