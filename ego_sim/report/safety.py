"""Safety and fidelity tables from ``episodes.csv`` rows: decision agreement (does the car execute
its policy?), which regions' perception errors caused the disagreements, the surrogate safety
measures per band and scenario, and the worst episodes.

A *scenario* is the row's ``scenario`` column where a campaign has one, else its paper
configuration (``config``), else its density. Every share carries its Wilson 95 % interval
(:class:`~ego_sim.report.stats.Share`).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ego_sim.report import svg
from ego_sim.report.cells import CI, esc, fig, pct, share_cell, short
from ego_sim.report.stats import Share
from ego_sim.report.tables import Row, as_float, bands_in, config_order, write_csv
from ego_sim.types import CONFIG_REGIONS

ALL = "all"
"""The scenario key of a band's pooled row."""

SSM_TTC_THRESHOLD_S = 3.0
"""SUMO's default TTC threshold (``ego_sim.traffic.ssm.THRESHOLDS``): below it an encounter is a conflict."""

SPREAD_FIGURES: tuple[tuple[str, str, str, float | None], ...] = (
    # column, title, unit, threshold line
    ("min_ttc_footprint_s", "Min time to collision, ego footprint (ours)", "s", SSM_TTC_THRESHOLD_S),
    ("min_ttc_s", "Min time to collision, SUMO SSM (conflicts only)", "s", SSM_TTC_THRESHOLD_S),
    ("max_drac_mps2", "Max deceleration rate to avoid a crash, SUMO SSM", "m/s²", 3.0),
    ("max_decel_mps2", "Max deceleration of the ego", "m/s²", 4.0),
)


def scenario_of(row: Row) -> str:
    """The row's scenario key (see the module docstring)."""
    if row.get("scenario"):
        return row["scenario"]
    if row.get("config"):
        return row["config"]
    density = as_float(row.get("density_veh_per_km_per_lane"))
    return f"{density:g} veh/km/lane" if density else row.get("kind", "")


def _ok(rows: Iterable[Row]) -> list[Row]:
    return [r for r in rows if r.get("status", "ok") == "ok"]


def _int(row: Row, key: str) -> int:
    value = as_float(row.get(key))
    return 0 if value is None else int(value)


def _order(rows: Sequence[Row]) -> list[str]:
    keys = list(dict.fromkeys(scenario_of(r) for r in rows))
    if all(len(k) == 4 and set(k) <= {"T", "F"} for k in keys):
        keys.sort(key=config_order)
    return keys


def groups(rows: Sequence[Row]) -> list[tuple[str, str, list[Row]]]:
    """(band, scenario, its successful rows) per band and scenario, then (band, "all", ...) per band."""
    good = _ok(rows)
    out = []
    for band in bands_in(good):
        mine = [r for r in good if r.get("band") == band]
        for key in _order(mine):
            out.append((band, key, [r for r in mine if scenario_of(r) == key]))
        out.append((band, ALL, mine))
    return out


# ----------------------------------------------------------------------------- decisions


@dataclass(frozen=True, slots=True)
class Agreement:
    """Decision agreement of a group: ``decisions`` scored, ``agreeing`` with the true state's action."""

    band: str
    scenario: str
    episodes: int
    first_correct: Share
    agreement: Share


def agreement_table(rows: Sequence[Row]) -> list[Agreement]:
    """Per band and scenario (and pooled per band): first-decision correct and decision agreement."""
    out = []
    for band, key, mine in groups(rows):
        scored = [r for r in mine if r.get("decisions_agreeing", "") != ""]  # older CSVs lack the column
        decisions = sum(_int(r, "decisions") for r in scored)
        agreeing = sum(_int(r, "decisions_agreeing") for r in scored)
        correct = sum(1 for r in mine if r.get("correct") == "True")
        out.append(Agreement(band, key, len(mine), Share(correct, len(mine)), Share(agreeing, decisions)))
    return out


def disagreement_causes(rows: Sequence[Row]) -> list[dict[str, object]]:
    """Per band and region: the disagreeing decisions at which the region was perceived wrong, and the
    region's false "free" (fp) and false "occupied" (fn) over all decisions."""
    out: list[dict[str, object]] = []
    good = _ok(rows)
    for band in bands_in(good):
        mine = [r for r in good if r.get("band") == band and r.get("decisions_agreeing", "") != ""]
        disagreeing = sum(_int(r, "decisions") - _int(r, "decisions_agreeing") for r in mine)
        decisions = sum(_int(r, "decisions") for r in mine)
        for region in CONFIG_REGIONS:
            caused = sum(_int(r, f"disagreements_{region}") for r in mine)
            out.append({
                "band": band,
                "region": region,
                "disagreements": disagreeing,
                "with_region_wrong": caused,
                "share": caused / disagreeing if disagreeing else None,
                "decisions": decisions,
                "false_free": sum(_int(r, f"free_{region}_fp") for r in mine),
                "false_occupied": sum(_int(r, f"free_{region}_fn") for r in mine),
            })  # fmt: skip
    return out


# ----------------------------------------------------------------------------- safety measures


def _values(rows: Iterable[Row], key: str) -> list[float]:
    return [v for r in rows if (v := as_float(r.get(key))) is not None and math.isfinite(v)]


def _median(values: Sequence[float]) -> float | None:
    return statistics.median(values) if values else None


@dataclass(frozen=True, slots=True)
class SafetyRow:
    """Outcome figures of a group of successful episodes."""

    band: str
    scenario: str
    episodes: int
    crashed: Share
    with_conflict: Share
    conflicts: int
    hard_braking: Share
    min_ttc_s: float | None
    min_ttc_footprint_s: float | None
    median_min_ttc_footprint_s: float | None
    max_drac_mps2: float | None
    median_max_decel_mps2: float | None
    max_decel_mps2: float | None
    median_max_jerk_mps3: float | None


def safety_table(rows: Sequence[Row]) -> list[SafetyRow]:
    out = []
    for band, key, mine in groups(rows):
        n = len(mine)
        measured = [r for r in mine if r.get("conflicts", "") != ""]  # older CSVs lack the SSM columns
        footprint = _values(mine, "min_ttc_footprint_s")
        decel = _values(mine, "max_decel_mps2")
        out.append(
            SafetyRow(
                band=band,
                scenario=key,
                episodes=n,
                crashed=Share(sum(1 for r in mine if r.get("crash")), n),
                with_conflict=Share(sum(1 for r in measured if _int(r, "conflicts") > 0), len(measured)),
                conflicts=sum(_int(r, "conflicts") for r in mine),
                hard_braking=Share(sum(1 for r in measured if _int(r, "hard_brakes") > 0), len(measured)),
                min_ttc_s=min(_values(mine, "min_ttc_s"), default=None),
                min_ttc_footprint_s=min(footprint, default=None),
                median_min_ttc_footprint_s=_median(footprint),
                max_drac_mps2=max(_values(mine, "max_drac_mps2"), default=None),
                median_max_decel_mps2=_median(decel),
                max_decel_mps2=max(decel, default=None),
                median_max_jerk_mps3=_median(_values(mine, "max_jerk_mps3")),
            )
        )
    return out


def spread(rows: Sequence[Row], key: str) -> tuple[list[str], list[str], dict[tuple[str, str], list[float]]]:
    """(scenarios, bands, values per (scenario, band)) of one figure, for :func:`ego_sim.report.svg.spread_plot`."""
    good = _ok(rows)
    bands = bands_in(good)
    scenarios = _order(good)
    values = {(s, b): _values((r for r in good if scenario_of(r) == s and r.get("band") == b), key) for s in scenarios
              for b in bands}  # fmt: skip
    return scenarios, bands, values


def _severity(row: Row) -> tuple[int, float, float, float]:
    ttc = [v for v in (as_float(row.get("min_ttc_s")), as_float(row.get("min_ttc_footprint_s"))) if v is not None]
    return (
        0 if row.get("crash") else 1,
        min(ttc, default=math.inf),
        -(as_float(row.get("max_drac_mps2")) or 0.0),
        -(as_float(row.get("max_decel_mps2")) or 0.0),
    )


def worst_episodes(rows: Sequence[Row], n: int = 15) -> list[Row]:
    """The ``n`` worst successful episodes: crashed first, then by the smallest time to collision (SSM
    or footprint), the largest DRAC, the hardest braking."""
    return sorted(_ok(rows), key=_severity)[:n]


WORST_COLUMNS = (
    "episode_id", "band", "scenario", "chosen_action", "crash", "crash_time_s", "min_ttc_s", "min_ttc_footprint_s",
    "max_drac_mps2", "conflicts", "max_decel_mps2", "hard_brakes", "decisions", "decisions_agreeing",
)  # fmt: skip


def _cell(x: object) -> object:
    if isinstance(x, Share):
        return x.percent()
    if isinstance(x, float):
        return round(x, 4)
    return "" if x is None else x


AGREEMENT_COLUMNS = (
    "band", "scenario", "episodes", "first_correct", "first_correct_rate", "decisions", "agreeing", "agreement_rate",
    "agreement_low", "agreement_high",
)  # fmt: skip
CAUSE_COLUMNS = (
    "band", "region", "disagreements", "with_region_wrong", "share", "decisions", "false_free", "false_occupied",
)  # fmt: skip


def _agreement_row(a: Agreement) -> list[object]:
    low, high = a.agreement.interval or (None, None)
    return [
        a.band, a.scenario, a.episodes, a.first_correct.percent(), _cell(a.first_correct.rate), a.agreement.n,
        a.agreement.k, _cell(a.agreement.rate), _cell(low), _cell(high),
    ]  # fmt: skip


def write_safety_tables(out_dir: Path, rows: Sequence[Row]) -> list[Path]:
    """``agreement.csv``, ``disagreement_causes.csv``, ``safety.csv`` and ``worst_episodes.csv``."""
    causes = disagreement_causes(rows)
    fields = list(SafetyRow.__dataclass_fields__)
    worst = worst_episodes(rows)
    return [
        write_csv(out_dir / "agreement.csv", AGREEMENT_COLUMNS, [_agreement_row(a) for a in agreement_table(rows)]),
        write_csv(
            out_dir / "disagreement_causes.csv", CAUSE_COLUMNS, [[_cell(c[h]) for h in CAUSE_COLUMNS] for c in causes]
        ),
        write_csv(out_dir / "safety.csv", fields, [[_cell(getattr(s, f)) for f in fields] for s in safety_table(rows)]),
        write_csv(
            out_dir / "worst_episodes.csv",
            WORST_COLUMNS,
            [[scenario_of(r) if c == "scenario" else r.get(c, "") for c in WORST_COLUMNS] for r in worst],
        ),
    ]


def safety_summary_text(rows: Sequence[Row]) -> str:
    """Per band: decision agreement, crashed and conflict episodes, each with its interval."""
    lines = ["Executes its policy and safety, per band (95% intervals):"]
    by_band = {s.band: s for s in safety_table(rows) if s.scenario == ALL}
    for a in agreement_table(rows):
        if a.scenario != ALL:
            continue
        s = by_band[a.band]
        lines.append(
            f"  {a.band:<5} decision agreement {a.agreement.percent()} of {a.agreement.n}; "
            f"crashed {s.crashed.percent()}; with an SSM conflict {s.with_conflict.percent()}; "
            f"min TTC {'-' if s.min_ttc_footprint_s is None else f'{s.min_ttc_footprint_s:.2f} s'} (footprint)"
        )
    return "\n".join(lines) if len(lines) > 1 else ""


# ----------------------------------------------------------------------------- the report's sections


def fidelity_section(rows: Sequence[Row]) -> str:
    """Does the car execute its policy: first decision and every decision against the true state's action."""
    table = agreement_table(rows)
    if not any(a.agreement.n for a in table):
        return ""
    head = (
        f"<tr><th class=l>band</th><th class=l>scenario</th><th>episodes</th><th>first decision {CI}</th>"
        f"<th>decisions</th><th>agreeing {CI}</th></tr>"
    )
    body = [
        f'<tr class="{"total" if a.scenario == ALL else ""}"><td class=l>{esc(a.band)}</td>'
        f"<td class=l>{esc(a.scenario)}</td><td>{a.episodes}</td><td>{share_cell(a.first_correct)}</td>"
        f"<td>{a.agreement.n}</td><td><b>{share_cell(a.agreement)}</b></td></tr>"
        for a in table
    ]
    causes = disagreement_causes(rows)
    cause_rows = [
        f"<tr><td class=l>{esc(c['band'])}</td><td class=l>{esc(c['region'])}</td><td>{c['with_region_wrong']} of "
        f"{c['disagreements']}</td><td>{pct(c['share'])}</td><td>{c['false_free']}</td>"  # type: ignore[arg-type]
        f"<td>{c['false_occupied']}</td></tr>"
        for c in causes
    ]
    return (
        "<h2>Executes its policy: decision agreement</h2>"
        '<p class="muted">Fidelity, not quality: at every decision, the action the policy gave on the '
        "perceived state against the action it gives on the true state (ground truth). First decision: "
        "the paper's correct. Disagreements are traced to the regions perceived wrong at them (one "
        "decision can have several); false free = a car there perceived as none. Also in agreement.csv "
        "and disagreement_causes.csv.</p>"
        f'<div class="scroll"><table id="agreement"><thead>{head}</thead><tbody>{"".join(body)}</tbody></table></div>'
        "<h3>Which regions' perception errors caused the disagreements</h3>"
        '<div class="wide"><table id="causes"><thead><tr><th class=l>band</th><th class=l>region</th>'
        "<th>disagreements with it wrong</th><th>share</th><th>false free (all decisions)</th>"
        f"<th>false occupied</th></tr></thead><tbody>{''.join(cause_rows)}</tbody></table></div>"
    )


def safety_section(rows: Sequence[Row]) -> str:
    """Outcome figures per band and scenario, their distributions, and the worst episodes."""
    table = safety_table(rows)
    if not table:
        return ""
    head = (
        "<tr><th class=l>band</th><th class=l>scenario</th><th>episodes</th>"
        f"<th>crashed {CI}</th><th>with an SSM conflict {CI}</th><th>conflicts</th>"
        "<th>min TTC SSM [s]</th><th>min TTC footprint [s]</th><th>median</th><th>max DRAC [m/s²]</th>"
        f"<th>hard braking {CI}</th><th>max decel [m/s²] median / max</th><th>jerk [m/s³] median</th></tr>"
    )
    body = [
        f'<tr class="{"total" if r.scenario == ALL else ""}"><td class=l>{esc(r.band)}</td>'
        f"<td class=l>{esc(r.scenario)}</td><td>{r.episodes}</td><td>{share_cell(r.crashed)}</td>"
        f"<td>{share_cell(r.with_conflict)}</td><td>{r.conflicts}</td><td>{fig(r.min_ttc_s)}</td>"
        f"<td>{fig(r.min_ttc_footprint_s)}</td><td>{fig(r.median_min_ttc_footprint_s)}</td>"
        f"<td>{fig(r.max_drac_mps2)}</td><td>{share_cell(r.hard_braking)}</td>"
        f"<td>{fig(r.median_max_decel_mps2)} / {fig(r.max_decel_mps2)}</td>"
        f"<td>{fig(r.median_max_jerk_mps3, '.0f')}</td></tr>"
        for r in table
    ]
    figures = []
    for key, title, unit, threshold in SPREAD_FIGURES:
        scenarios, bands, values = spread(rows, key)
        figures.append(
            f"<figure>{svg.spread_plot(scenarios, values, bands, title, unit, threshold=threshold)}</figure>"
        )
    worst = worst_episodes(rows, 10)
    cols = WORST_COLUMNS
    worst_rows = [
        "<tr>"
        + "".join(
            f"<td class=l>{esc(scenario_of(r) if c == 'scenario' else r.get(c, ''))}</td>"
            if c in ("episode_id", "scenario")
            else f"<td>{esc(short(r.get(c, '')))}</td>"
            for c in cols
        )
        + "</tr>"
        for r in worst
    ]
    return (
        "<h2>Safety: crashes and surrogate safety measures</h2>"
        "<p class=\"muted\">Quality, not fidelity. SSM: SUMO's safety device on the ego's twin (one lane at a "
        "time); an encounter is a conflict below TTC 3 s, above DRAC 3 m/s² or below PET 2 s (SUMO's defaults). "
        "Footprint TTC: ours, every step, against every car whose path overlaps the ego's, both lanes during "
        "a lane change. Hard braking: decelerating beyond 4 m/s². Also in safety.csv.</p>"
        f'<div class="scroll"><table id="safety"><thead>{head}</thead><tbody>{"".join(body)}</tbody></table></div>'
        f'<h3>Distributions per scenario and band</h3><div class="stack">{"".join(figures)}</div>'
        '<h3>Worst episodes first</h3><p class="muted">Crashed first, then by the smallest time to collision, '
        "the largest DRAC, the hardest braking. Also in worst_episodes.csv.</p>"
        f'<div class="scroll"><table id="worst"><thead><tr>{"".join(f"<th>{esc(c)}</th>" for c in cols)}</tr>'
        f"</thead><tbody>{''.join(worst_rows)}</tbody></table></div>"
    )
