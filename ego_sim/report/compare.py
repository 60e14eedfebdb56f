"""Policies side by side: every policy of a campaign on the same scenarios and seeds, best first.

Quality, not fidelity (the docs' two kinds of figure): per policy, and per policy and scenario,

* ``crashes``: episodes that ended in a crash, a share with its Wilson 95 % interval;
* ``conflicts``: episodes with a conflict: SUMO's SSM conflict count when episodes.csv has it
  (column ``conflicts``), else a time to collision below :data:`CONFLICT_TTC_S` (``min_ttc_s``);
* ``executes_policy``: the first decision was the policy's action on the true state, and
  ``agreement``: every decision's (``decisions_agreeing`` of ``decisions``, pooled) (fidelity; the
  ``sumo`` policy has no decision);
* ``min_ttc_s``: the smallest time to collision over the group's episodes (our footprint TTC,
  ``min_ttc_footprint_s``, where episodes.csv has it, else ``min_ttc_s``) [s];
* ``mean_distance_m`` and ``overtakes_completed``: progress.

Best first: fewer crashes, then fewer conflicts, then more distance (a policy that never crashes
because it never moves is still ranked by its conflicts first).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from ego_sim.report import svg
from ego_sim.report.cells import esc
from ego_sim.report.stats import Share
from ego_sim.report.tables import write_frame

Row = dict[str, str]

CONFLICT_TTC_S = 1.5
"""An episode whose time to collision fell below this has a conflict (the common TTC threshold of SUMO's SSM
device and of the surrogate-safety literature) [s]."""

RATES = ("crashes", "conflicts", "executes_policy", "agreement")


def conflicted(row: Row) -> bool:
    """Whether an episode had a conflict (see the module docstring)."""
    if row.get("conflicts", "") != "":
        return float(row["conflicts"]) > 0
    ttc = row.get("min_ttc_s", "")
    return ttc != "" and float(ttc) < CONFLICT_TTC_S


def _sum(rows: Sequence[Row], column: str) -> int:
    return sum(int(float(r.get(column) or 0)) for r in rows)


def _has(rows: Sequence[Row], column: str) -> bool:
    return any(r.get(column, "") != "" for r in rows)


def _ttc(row: Row) -> float | None:
    value = row.get("min_ttc_footprint_s", "") if "min_ttc_footprint_s" in row else row.get("min_ttc_s", "")
    return float(value) if value not in ("", None) else None


def has_policies(rows: Sequence[Row]) -> bool:
    """Whether the campaign compares policies (more than one) or plays library scenarios."""
    mine = policy_rows(rows)
    return len({r["policy"] for r in mine}) > 1 or any(r.get("kind") == "scenarios" for r in mine)


def policy_rows(rows: Sequence[Row]) -> list[Row]:
    """The finished episodes that name a policy."""
    return [r for r in rows if r.get("status", "ok") == "ok" and r.get("policy")]


def comparison(rows: Sequence[Row], by: Sequence[str] = ()) -> pd.DataFrame:
    """One row per policy (and per value of the ``by`` columns), with each rate's share and interval, best first
    within each group."""
    mine = policy_rows(rows)
    groups: dict[tuple[str, ...], list[Row]] = {}
    for r in mine:
        groups.setdefault((*(r.get(c, "") for c in by), r["policy"]), []).append(r)
    out = []
    for key, rs in groups.items():
        n = len(rs)
        decided = [r for r in rs if r.get("chosen_action")]
        shares = {
            "crashes": Share(sum(r.get("crash", "") not in ("", "None") for r in rs), n),
            "conflicts": Share(sum(conflicted(r) for r in rs), n),
            "executes_policy": Share(sum(r.get("correct") == "True" for r in decided), len(decided)),
            "agreement": Share(
                _sum(rs, "decisions_agreeing"), _sum(rs, "decisions") if _has(rs, "decisions_agreeing") else 0
            ),
        }
        record: dict[str, object] = dict(zip((*by, "policy"), key, strict=True))
        record["episodes"] = n
        for name, share in shares.items():
            record[name] = share.k
            record[f"{name}_n"] = share.n
            record[f"{name}_rate"] = share.rate
            low, high = share.interval or (None, None)
            record[f"{name}_low"], record[f"{name}_high"] = low, high
        ttcs = [_ttc(r) for r in rs]
        known = [t for t in ttcs if t is not None]
        record["min_ttc_s"] = min(known) if known else None
        record["mean_distance_m"] = sum(float(r.get("distance_m") or 0.0) for r in rs) / n
        record["overtakes_completed"] = sum(int(float(r.get("overtakes_completed") or 0)) for r in rs)
        out.append(record)
    df = pd.DataFrame(out)
    if df.empty:
        return df
    df["_dist"] = -df["mean_distance_m"]
    df = df.sort_values([*by, "crashes_rate", "conflicts_rate", "_dist"], kind="stable").drop(columns="_dist")
    return df.reset_index(drop=True)


def ranking(rows: Sequence[Row]) -> list[str]:
    """The policies, best first (:func:`comparison` over every episode)."""
    return [str(p) for p in comparison(rows)["policy"]]


def write_comparison_tables(out_dir: Path, rows: Sequence[Row]) -> list[Path]:
    """``policies.csv`` (per policy) and ``policies_by_scenario.csv`` (per scenario, band and policy)."""
    paths = []
    by_scenario = [c for c in ("scenario", "config", "band") if any(r.get(c) for r in rows)]
    for name, by in (("policies.csv", ()), ("policies_by_scenario.csv", by_scenario)):
        paths.append(write_frame(out_dir / name, comparison(rows, by)))
    return paths


def comparison_text(rows: Sequence[Row]) -> str:
    """The per-policy comparison for the CLI summary, best first."""
    df = comparison(rows)
    lines = ["Policies, best first (quality: crashes, conflicts; fidelity: executes its policy):"]
    for r in df.itertuples(index=False):
        parts = []
        for name in RATES:
            share = Share(int(getattr(r, name)), int(getattr(r, f"{name}_n")))
            parts.append(f"{name.replace('_', ' ')} {share.k}/{share.n} {share.percent()}")
        ttc = "–" if r.min_ttc_s is None or r.min_ttc_s != r.min_ttc_s else f"{r.min_ttc_s:.2f} s"
        lines.append(
            f"  {r.policy:<22} " + "; ".join(parts) + f"; min TTC {ttc}; {r.mean_distance_m:.0f} m mean distance"
        )
    return "\n".join(lines)


RATE_TITLES = {
    "crashes": "crashed episodes",
    "conflicts": f"episodes with a conflict (TTC < {CONFLICT_TTC_S:g} s)",
    "executes_policy": "first decision executes its policy",
    "agreement": "decisions agreeing with the policy on the true state",
}


def section(rows: Sequence[Row]) -> str:
    """The policies side by side: a table best first, and per rate a plot per band with 95% intervals."""
    df = comparison(rows)
    head = "".join(f"<th>{esc(RATE_TITLES[n])}</th>" for n in RATES)
    body = []
    for r in df.itertuples(index=False):
        cells = "".join(
            f"<td>{esc(Share(int(getattr(r, n)), int(getattr(r, f'{n}_n'))).percent())}</td>" for n in RATES
        )
        body.append(f"<tr><td>{esc(r.policy)}</td><td>{r.episodes}</td>{cells}<td>{r.mean_distance_m:.0f}</td></tr>")
    by_band = comparison(rows, ("band",))
    policies = [str(p) for p in df["policy"]]
    bands = list(dict.fromkeys(str(b) for b in by_band["band"]))
    plots = []
    for name in RATES:
        values: dict[tuple[str, str], float | None] = {}
        intervals: dict[tuple[str, str], tuple[float, float]] = {}
        for r in by_band.itertuples(index=False):
            n = int(getattr(r, f"{name}_n"))
            values[(str(r.band), str(r.policy))] = None if n == 0 else round(float(getattr(r, f"{name}_rate")), 3)
            if n:
                intervals[(str(r.band), str(r.policy))] = (
                    float(getattr(r, f"{name}_low")),
                    float(getattr(r, f"{name}_high")),
                )
        title = f"{RATE_TITLES[name]} (share)"
        plots.append(f"<figure>{svg.grouped_bars(bands, policies, values, title, intervals=intervals)}</figure>")
    return (
        "<h2>Policies side by side</h2>"
        '<p class="muted">Every policy on the same scenarios and seeds, best first (fewer crashes, then fewer '
        "conflicts, then more distance). Crashes and conflicts judge the policy (quality); the first decision "
        "executing the policy judges the car (fidelity). Shares with their Wilson 95% intervals; per scenario "
        "in policies_by_scenario.csv.</p>"
        f"<table><tr><th>policy</th><th>episodes</th>{head}<th>mean distance [m]</th></tr>{''.join(body)}</table>"
        + "".join(plots)
    )
