"""A campaign's sweep: how each swept episode parameter moves the outcome.

A campaign spec sweeps a field by giving it a list (``gamma = [0.5, 0.9, 0.99]``,
``lidar_noise_std_m = [0.1, 0.3]``); ``campaign.json`` keeps the sweep under ``"sweep"`` and
every row of ``episodes.csv`` has a column for every episode parameter. The band and the
scenario cell (config, density, library scenario) have report sections of their own; every
other swept field gets one table here, one row per (value, band):

* fidelity: the first decision executing the policy, and every decision's agreement with the
  policy's action on the true state (``decisions_agreeing`` of ``decisions``, pooled);
* quality: episodes that crashed, and episodes with a conflict (:func:`ego_sim.report.compare`'s
  definition);
* perception: the mean occupancy accuracy of the sensors episodes;
* progress: the mean distance.

Shares come with their Wilson 95 % intervals (:mod:`ego_sim.report.stats`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

import pandas as pd

from ego_sim.report import svg
from ego_sim.report.compare import conflicted
from ego_sim.report.stats import Share
from ego_sim.report.tables import write_frame

Row = dict[str, str]

OWN_SECTIONS = frozenset({"band", "config", "density_veh_per_km_per_lane", "scenario"})
"""Swept fields the report shows in sections of their own."""

RATES: dict[str, str] = {
    "executes_policy": "executes its policy",
    "agreement": "decisions agreeing",
    "crashes": "crashed",
    "conflicts": "with a conflict",
}


def swept_fields(campaign: Mapping[str, Any]) -> list[str]:
    """The swept episode parameters this module reports, in the spec's expansion order.

    Only names of :class:`~ego_sim.spec.EpisodeSpec` fields count: ``campaign.json`` is data,
    and a field name becomes a file name (:func:`write_sweep_tables`).
    """
    from ego_sim.spec import spec_fields

    sweep = campaign.get("sweep")
    if not isinstance(sweep, dict):
        return []
    known = spec_fields()
    return [f for f in sweep if f in known and f not in OWN_SECTIONS]


def _value_key(value: str) -> tuple[int, float, str]:
    try:
        return 0, float(value), value
    except ValueError:
        return 1, 0.0, value


def _number(row: Row, column: str) -> float | None:
    value = row.get(column, "")
    try:
        return float(value) if value not in ("", "None") else None
    except ValueError:
        return None


def sweep_table(rows: Sequence[Row], field: str) -> pd.DataFrame:
    """One row per (value of ``field``, band) over the finished episodes, values in numeric order."""
    groups: dict[tuple[str, str], list[Row]] = {}
    for r in rows:
        if r.get("status", "ok") == "ok":
            groups.setdefault((r.get(field, ""), r.get("band", "")), []).append(r)
    out = []
    for (value, band), rs in sorted(groups.items(), key=lambda kv: (_value_key(kv[0][0]), kv[0][1])):
        decided = [r for r in rs if r.get("chosen_action")]
        agree = [r for r in rs if r.get("decisions_agreeing", "") != ""]
        shares = {
            "executes_policy": Share(sum(r.get("correct") == "True" for r in decided), len(decided)),
            "agreement": Share(
                sum(int(_number(r, "decisions_agreeing") or 0) for r in agree),
                sum(int(_number(r, "decisions") or 0) for r in agree),
            ),
            "crashes": Share(sum(r.get("crash", "") not in ("", "None") for r in rs), len(rs)),
            "conflicts": Share(sum(conflicted(r) for r in rs), len(rs)),
        }
        record: dict[str, object] = {field: value, "band": band, "episodes": len(rs)}
        for name, share in shares.items():
            low, high = share.interval or (None, None)
            record.update({name: share.k, f"{name}_n": share.n, f"{name}_rate": share.rate})
            record.update({f"{name}_low": low, f"{name}_high": high})
        accuracy = [a for a in (_number(r, "occupancy_accuracy") for r in rs) if a is not None]
        record["occupancy_accuracy"] = sum(accuracy) / len(accuracy) if accuracy else None
        record["mean_distance_m"] = sum(_number(r, "distance_m") or 0.0 for r in rs) / len(rs)
        out.append(record)
    return pd.DataFrame(out)


def write_sweep_tables(out_dir: Path, rows: Sequence[Row], campaign: Mapping[str, Any]) -> list[Path]:
    """``sweep_<field>.csv`` for every swept field (see :func:`swept_fields`)."""
    paths = []
    for field in swept_fields(campaign):
        paths.append(write_frame(out_dir / f"sweep_{field}.csv", sweep_table(rows, field)))
    return paths


def section(rows: Sequence[Row], campaign: Mapping[str, Any]) -> str:
    """The report's "Sweep" section: per swept field a table and a plot per rate; "" without a sweep."""
    fields = swept_fields(campaign)
    if not fields:
        return ""
    parts = [
        "<h2>Sweep</h2>",
        '<p class="muted">Each swept episode parameter against the outcome, per band: shares with their Wilson '
        f"95% intervals; the tables are also in sweep_&lt;field&gt;.csv. Swept: {escape(', '.join(fields))}.</p>",
    ]
    for field in fields:
        parts.append(_field(rows, field))
    return "".join(parts)


def _field(rows: Sequence[Row], field: str) -> str:
    df = sweep_table(rows, field)
    name = escape(field)
    head = "".join(f"<th>{escape(title)}</th>" for title in RATES.values())
    body = []
    for r in df.to_dict("records"):
        cells = "".join(f"<td>{escape(Share(int(r[k]), int(r[f'{k}_n'])).percent())}</td>" for k in RATES)
        accuracy = "–" if r["occupancy_accuracy"] is None else f"{100 * float(r['occupancy_accuracy']):.2f}%"
        body.append(
            f"<tr><td>{escape(str(r[field]))}</td><td class='l'>{escape(str(r['band']))}</td><td>{r['episodes']}</td>"
            f"{cells}<td>{accuracy}</td><td>{float(r['mean_distance_m']):.0f}</td></tr>"
        )
    values = list(dict.fromkeys(str(v) for v in df[field])) if not df.empty else []
    bands = list(dict.fromkeys(str(b) for b in df["band"])) if not df.empty else []
    plots = []
    for key, title in RATES.items():
        shares: dict[tuple[str, str], float | None] = {}
        intervals: dict[tuple[str, str], tuple[float, float]] = {}
        for r in df.to_dict("records"):
            cell = (str(r[field]), str(r["band"]))
            shares[cell] = None if not r[f"{key}_n"] else round(float(r[f"{key}_rate"]), 3)
            if r[f"{key}_n"]:
                intervals[cell] = (float(r[f"{key}_low"]), float(r[f"{key}_high"]))
        chart = svg.grouped_bars(values, bands, shares, f"{title} by {field} (share)", intervals=intervals)
        plots.append(f"<figure>{chart}</figure>")
    return (
        f"<h3>{name}</h3>"
        f'<div class="wide"><table><tr><th>{name}</th><th class="l">band</th><th>episodes</th>{head}'
        f"<th>occupancy accuracy</th><th>mean distance [m]</th></tr>{''.join(body)}</table></div>"
        f'<div class="grid">{"".join(plots)}</div>'
    )
