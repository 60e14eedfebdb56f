"""``report.html``: one self-contained page (inline CSS, inline SVG, a few lines of inline JS).

It opens offline: nothing is fetched (videos, when a campaign recorded them, are files in the
campaign folder, linked by relative path). Every string that comes from a spec, a CSV, or a
JSON file goes through :func:`html.escape` (:func:`_e`). The page fits a 700 px window
without scrolling sideways: wide tables scroll inside their own box.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from html import escape
from pathlib import Path
from typing import Any
from urllib.parse import quote

from ego_sim.provenance import KEYS as PROVENANCE_KEYS
from ego_sim.report import compare, safety, svg, sweep
from ego_sim.report.stats import Share
from ego_sim.report.tables import (
    ACTIONS,
    DENSITY_METRICS,
    OTHER,
    OUTLIER_FACTOR,
    PAPER_CONFUSION,
    PERCEPTION_REGIONS,
    RATE_NOTE,
    UNTIMED,
    Row,
    action_title,
    band_summaries,
    bands_in,
    confusion,
    density_pooled,
    density_rows,
    median_wall_s,
    outliers,
    perception_table,
    scenario_table,
    stage_columns,
    timings,
)
from ego_sim.spec import replay_command
from ego_sim.types import CONFIG_REGIONS

VIDEOS_DIR = "videos"
"""A campaign folder's videos: ``videos/<episode_id>.mp4``, shown beside the episode's row."""


def _e(value: object) -> str:
    return escape("" if value is None else str(value), quote=True)


_CSS = """
:root{--fg:#1b1f24;--muted:#5b6570;--line:#dde1e6;--bg:#fff;--accent:#2166ac}
*{box-sizing:border-box}
body{margin:0;font:14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;color:var(--fg);background:#f6f7f9}
main{max-width:1240px;margin:0 auto;padding:18px 22px 60px;background:var(--bg)}
@media (max-width:760px){main{padding:12px 10px 40px}td .ci{display:block}}
h1{font-size:22px;margin:4px 0 2px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid var(--line);
padding-bottom:4px}h3{font-size:14px;margin:14px 0 6px}
.muted{color:var(--muted)}.facts{display:flex;flex-wrap:wrap;gap:6px 18px;margin:8px 0 4px;padding:0}
.facts li{list-style:none;overflow-wrap:anywhere}.facts b{font-weight:600}
dl.prov{display:grid;grid-template-columns:max-content minmax(0,1fr);gap:1px 12px;margin:8px 0;font-size:13px}
dl.prov dt{color:var(--muted)}dl.prov dd{margin:0;overflow-wrap:anywhere}
code{font:12px/1.4 ui-monospace,SFMono-Regular,Menlo,monospace;background:#f0f2f5;padding:0 3px}
.grid{display:flex;flex-wrap:wrap;gap:14px 22px;align-items:flex-start}.grid>figure{min-width:0;max-width:100%}
figure{margin:0}figcaption{font-size:12px;color:var(--muted);text-align:center}
.stack>figure{margin:0 0 14px}tr.total td{font-weight:600;background:#f7f8fa}
table{border-collapse:collapse;font-size:13px}th,td{padding:3px 8px;border-bottom:1px solid var(--line);
text-align:right;white-space:nowrap}th{background:#f0f2f5;font-weight:600;position:sticky;top:0;
white-space:normal;vertical-align:bottom;min-width:3em}
th[colspan]{text-align:center}td.l,th.l{text-align:left}.best{background:#e3eefa;font-weight:600}.ci{color:var(--muted);font-size:12px}.nb{white-space:nowrap}
.bad{color:#b2182b;font-weight:600}.good{color:#1a7f37}
.scroll{max-height:560px;overflow:auto;border:1px solid var(--line)}.wide{overflow-x:auto;max-width:100%}
table.sortable th{cursor:pointer;user-select:none}table.sortable th[aria-sort=ascending]::after{content:" ▲"}
table.sortable th[aria-sort=descending]::after{content:" ▼"}
input[type=search]{padding:4px 8px;margin:6px 0;width:320px;max-width:100%}
svg{max-width:100%;height:auto}.err{white-space:normal;min-width:16em;max-width:420px;text-align:left}
details video{display:block;max-width:70vw;margin:4px 0}#density th{min-width:5em}
"""

_JS = """
(function(){
  function key(v){var n=parseFloat(v);return (v!==""&&isFinite(v))?n:null;}
  function sortBy(table,col,th){
    var body=table.tBodies[0],rows=Array.prototype.slice.call(body.rows);
    var dir=th.getAttribute("aria-sort")==="ascending"?-1:1;
    rows.sort(function(a,b){
      var x=a.cells[col].textContent.trim(),y=b.cells[col].textContent.trim();
      var kx=key(x),ky=key(y);
      if(kx!==null&&ky!==null){return (kx-ky)*dir;}
      return x.localeCompare(y,undefined,{numeric:true})*dir;
    });
    rows.forEach(function(r){body.appendChild(r);});
    Array.prototype.forEach.call(th.parentNode.cells,function(c){c.setAttribute("aria-sort","none");});
    th.setAttribute("aria-sort",dir===1?"ascending":"descending");
  }
  document.querySelectorAll("table.sortable").forEach(function(table){
    Array.prototype.forEach.call(table.tHead.rows[0].cells,function(th,i){
      th.setAttribute("aria-sort","none");th.tabIndex=0;th.title="sort";
      th.addEventListener("click",function(){sortBy(table,i,th);});
      th.addEventListener("keydown",function(ev){if(ev.key==="Enter"){sortBy(table,i,th);}});
    });
    table.setAttribute("data-sortable","ready");
  });
  document.querySelectorAll("input[data-filter]").forEach(function(box){
    var table=document.getElementById(box.getAttribute("data-filter"));
    box.addEventListener("input",function(){
      var q=box.value.toLowerCase();
      Array.prototype.forEach.call(table.tBodies[0].rows,function(r){
        r.style.display=r.textContent.toLowerCase().indexOf(q)>=0?"":"none";});
    });
  });
  document.documentElement.setAttribute("data-js","ready");
  document.documentElement.setAttribute("data-charts",String(document.querySelectorAll("svg.chart").length));
})();
"""

EPISODE_COLUMNS: tuple[str, ...] = (
    "episode_id",
    "config",
    "density_veh_per_km_per_lane",
    "band",
    "repetition",
    "seed",
    "status",
    "ideal_action",
    "chosen_action",
    "correct",
    "crash",
    "crash_time_s",
    "end_reason",
    "sim_time_s",
    "wall_time_s",
    "distance_m",
    "mean_speed_mps",
    "overtakes_started",
    "min_ttc_s",
    "occupancy_accuracy",
    "velocity_rmse_mps",
    "lane_offset_rms_m",
    "error",
)


def render(
    rows: Sequence[Row], campaign: dict[str, Any], policy: dict[str, Any] | None, *, folder: Path | None = None
) -> str:
    """The whole page. ``folder``: the campaign folder, where ``videos/<episode_id>.mp4`` are looked for."""
    name = str(campaign.get("name") or (rows[0].get("campaign") if rows else "") or "campaign")
    body = [_header(rows, campaign, name)]
    if any(r.get("kind") == "paper" for r in rows):
        body.append(_paper(rows))
    if any(r.get("kind") == "density" for r in rows):
        body.append(_density(rows))
    body.append(sweep.section(rows, campaign))
    body.append(_fidelity(rows))
    body.append(_safety(rows))
    if compare.has_policies(rows):
        body.append(_policies(rows))
    body.append(_perception(rows))
    body.append(_policy(policy))
    body.append(_speed(rows))
    body.append(_episodes(rows, videos_in(folder) if folder is not None else set()))
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(name)} — ego-sim report</title><style>{_CSS}</style></head>"
        f"<body><main>{''.join(body)}</main><script>{_JS}</script></body></html>\n"
    )


def videos_in(folder: Path) -> set[str]:
    """The episode ids that have a video in ``folder/videos``."""
    return {p.stem for p in (folder / VIDEOS_DIR).glob("*.mp4")}


# ----------------------------------------------------------------------------- header


PROVENANCE_TITLES: dict[str, str] = {
    "sumo_version": "SUMO",
    "mujoco_version": "MuJoCo",
    "problog_version": "ProbLog",
    "python_version": "Python",
    "date": "date",
}


def _header(rows: Sequence[Row], campaign: dict[str, Any], name: str) -> str:
    ok = sum(1 for r in rows if r.get("status") == "ok")
    failed = len(rows) - ok
    facts = [
        ("kind", campaign.get("kind") or ", ".join(sorted({r.get("kind", "") for r in rows}))),
        ("perception", campaign.get("perception") or ", ".join(sorted({r.get("perception", "") for r in rows}))),
        ("episodes", f"{len(rows)}" + (f" of {campaign['episodes']}" if campaign.get("episodes") else "")),
        ("ok", ok),
        ("failed", failed),
    ]
    for key, title in (
        ("duration_s", "duration [s]"),
        ("seed", "campaign seed"),
        ("repetitions", "repetitions"),
        ("step_length_s", "step [s]"),
        ("decision_hz", "decisions [Hz]"),
        ("rules", "rules"),
    ):
        if campaign.get(key) not in (None, ""):
            facts.append((title, campaign[key]))
    items = "".join(f"<li><b>{_e(k)}</b>: <span>{_e(v)}</span></li>" for k, v in facts)
    desc = f'<p class="muted">{_e(campaign.get("description"))}</p>' if campaign.get("description") else ""
    return f'<h1>Campaign {_e(name)}</h1>{desc}{_provenance(campaign)}<ul class="facts">{items}</ul>'


def _provenance(campaign: dict[str, Any]) -> str:
    """What produced these results, from ``campaign.json`` (its ``provenance`` object, or top-level keys)."""
    nested = campaign.get("provenance")
    source = nested if isinstance(nested, dict) else campaign
    p = {k: str(source[k]) for k in PROVENANCE_KEYS if source.get(k) not in (None, "")}
    if not p:
        return '<p class="muted" id="provenance">Provenance: not recorded in campaign.json.</p>'
    items: list[tuple[str, str]] = []
    if "ego_sim_version" in p or "git_commit" in p:
        code = _e(p.get("ego_sim_version", "?"))
        if "git_commit" in p:
            code += f' · commit <code title="{_e(p["git_commit"])}">{_e(p["git_commit"][:10])}</code>'
            if p.get("git_dirty") == "yes":
                code += ' <span class="bad">+ uncommitted changes</span>'
        items.append(("ego-sim", code))
    versions = [f"{title} {_e(p[k])}" for k, title in PROVENANCE_TITLES.items() if k != "date" and k in p]
    if versions:
        items.append(("simulators", " · ".join(versions)))
    for key, title in (("road", "road"), ("rules", "rules")):
        file, digest = p.get(f"{key}_file"), p.get(f"{key}_sha256")
        if file or digest:
            text = _e(file or "?") + (
                f' · sha256 <code title="{_e(digest)}">{_e(digest[:12])}</code>' if digest else ""
            )
            items.append((title, text))
    if "command_line" in p:
        items.append(("command", f"<code>{_e(p['command_line'])}</code>"))
    if "date" in p:
        items.append(("date", _e(p["date"])))
    rows = "".join(f"<dt>{_e(k)}</dt><dd>{v}</dd>" for k, v in items)
    return f'<dl class="prov" id="provenance">{rows}</dl>'


# ----------------------------------------------------------------------------- paper campaign


_CI = '<span class="nb">[95% CI]</span>'


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}%"


def _share(share: Share) -> str:
    """``92.5% [87.3–95.7]`` with the interval in small print; ``–`` without episodes."""
    text = share.percent()
    if "[" not in text:
        return text
    rate, _, rest = text.partition(" ")
    return f'{rate} <span class="ci">{rest}</span>'


def _paper(rows: Sequence[Row]) -> str:
    summaries = band_summaries(rows)
    head = (
        "<tr><th class=l>band</th><th>episodes</th><th>failed</th><th>correct</th>"
        f"<th>correct rate {_CI}</th><th>paper rate</th><th>crashes</th>"
        f"<th>crashed episodes {_CI}</th><th>crashes per 100 km {_CI}</th><th>paper crashes</th></tr>"
    )
    body = []
    for s in summaries:
        kinds = ", ".join(f"{t} {n}" for t, n in s.crashes.items() if n)
        per_km = s.crashes_per_100km
        km = "–" if per_km is None else _interval(per_km[0], per_km[1], per_km[2], ".2f")
        body.append(
            f'<tr><td class=l>{_e(s.band)}</td><td>{s.episodes}</td><td class="{"bad" if s.failed else ""}">'
            f"{s.failed}</td><td>{s.correct if s.ok else '–'}</td><td><b>{_share(s.correct_share)}</b></td>"
            f"<td>{_pct(s.paper_correct_rate)}</td>"
            f"<td><b>{s.crash_total if s.ok else '–'}</b>{f' ({_e(kinds)})' if kinds else ''}</td>"
            f"<td>{_share(s.crash_share)}</td><td>{km}</td>"
            f"<td>{_e(s.paper_crashes if s.paper_crashes is not None else '–')}</td></tr>"
        )
    out = [
        "<h2>Behavior selection against the paper</h2>",
        '<p class="muted">Correct = the car <em>executes its policy</em>: the behavior it committed to at the '
        "first decision equals the policy's action for the scene (Table 1's ideal action). That is fidelity, "
        "not a judgement of the policy: crashes and conflicts judge the policy. "
        "The paper ran 160 episodes per band (Sect. 5: 92.5% slow, 88.1% fast; 4 and 7 crashes). "
        "Brackets: 95% intervals (Wilson's for shares of episodes, the score interval for crashes per "
        "distance); with 0 failures in n episodes the upper bound is about 3/n.</p>",
        f'<div class="wide"><table id="bands"><thead>{head}</thead><tbody>{"".join(body)}</tbody></table></div>',
        f'<p class="muted">{_e(RATE_NOTE)}.</p>' if any(s.crashes_per_100km is None for s in summaries) else "",
        _scenarios(rows),
        "<h3>Confusion matrices (rows: ideal action, columns: chosen action)</h3>",
    ]
    for s in summaries:
        m = confusion(rows, s.band)
        cols = [action_title(c) if c != OTHER else OTHER for c in m.cols]
        figs = [
            f"<figure>{svg.heatmap(m.counts, [action_title(a) for a in m.rows], cols, f'ours, {s.band} band')}"
            f"<figcaption>{m.total} successful episodes, {m.correct} correct</figcaption></figure>"
        ]
        paper = PAPER_CONFUSION.get(s.band)
        if paper is not None:
            table = {"slow": "Table 2", "fast": "Table 3"}[s.band]
            titles = [action_title(a) for a in ACTIONS]
            figs.append(
                f"<figure>{svg.heatmap(paper, titles, titles, f'paper, {table}')}"
                f"<figcaption>the paper's {table}, 160 episodes</figcaption></figure>"
            )
        out.append(f'<div class="grid">{"".join(figs)}</div>')
    bands = [s.band for s in summaries]
    types = list(next(iter(summaries)).crashes) if summaries else []
    rates: dict[tuple[str, str], float | None] = {}
    intervals: dict[tuple[str, str], tuple[float, float]] = {}
    for s in summaries:
        rates[(s.band, "ours")] = None if s.correct_rate is None else round(100 * s.correct_rate, 1)
        if s.correct_share.interval is not None:
            low, high = s.correct_share.interval
            intervals[(s.band, "ours")] = (round(100 * low, 1), round(100 * high, 1))
        if s.paper_correct_rate is not None:
            rates[(s.band, "paper")] = 100 * s.paper_correct_rate
    series = ["ours", "paper"] if any(s.paper_correct_rate for s in summaries) else ["ours"]
    crashes = {(s.band, t): (float(s.crashes[t]) if s.ok else None) for s in summaries for t in types}
    reference = {s.band: float(s.paper_crashes) for s in summaries if s.paper_crashes is not None}
    out.append('<h3>Executes its policy (correct rate) and crashes by band</h3><div class="grid">')
    out.append(f"<figure>{svg.grouped_bars(bands, series, rates, 'correct [%]', intervals=intervals)}</figure>")
    out.append(f"<figure>{svg.grouped_bars(bands, types, crashes, 'ego crashes', reference=reference)}</figure>")
    out.append("</div>")
    return "".join(out)


def _scenarios(rows: Sequence[Row]) -> str:
    """Correct and crashed episodes per configuration and band, as a small heat-map."""
    table = scenario_table(rows)
    table = table[table["config"] != ""]
    if table.empty:
        return ""
    bands = list(dict.fromkeys(table["band"]))
    labels = {
        c: f"{c} {action_title(a)}" if a else c for c, a in zip(table["config"], table["ideal_action"], strict=True)
    }
    cells: dict[tuple[str, str, str], svg.Cell] = {}
    for r in table.itertuples(index=False):
        label, n, failed = labels[str(r.config)], int(r.ok), int(r.failed)
        where = f"{r.config}, {r.band} band"
        note = f"; {failed} failed" if failed else ""
        if n == 0:
            cells[(label, str(r.band), "correct")] = (None, "–", f"{where}: all {failed} episodes failed")
            cells[(label, str(r.band), "crashes")] = (None, "–", f"{where}: all {failed} episodes failed")
            continue
        correct, crashed = Share(int(r.correct), n), Share(int(r.crashes), n)
        cells[(label, str(r.band), "correct")] = (
            1.0 - float(correct.rate or 0.0),
            f"{correct.k}/{n}",
            f"{where}: {correct.k} of {n} correct, {correct.percent()}{note}",
        )
        cells[(label, str(r.band), "crashes")] = (
            float(crashed.rate or 0.0),
            f"{crashed.k}/{n}" if crashed.k else "0",
            f"{where}: {crashed.k} of {n} crashed, {crashed.percent()}{note}",
        )
    grid = svg.rate_grid(
        list(dict.fromkeys(labels.values())),
        [(band, ("correct", "crashes")) for band in bands],
        cells,
        "Per scenario: correct and crashed episodes",
        row_title="scenario",
    )
    return (
        "<h3>Per scenario</h3>"
        '<p class="muted">One row per configuration (T = free, F = occupied, in the order N, NW, SW, W); '
        "the redder a cell, the more episodes went wrong; hover for the rate and its 95% interval. "
        "Also in scenarios.csv.</p>"
        f'<figure id="scenarios">{grid}</figure>'
    )


# ----------------------------------------------------------------------------- fidelity and safety


def _fig(x: float | None, fmt: str = ".2f") -> str:
    return "–" if x is None else format(x, fmt)


def _fidelity(rows: Sequence[Row]) -> str:
    """Does the car execute its policy: first decision and every decision against the true state's action."""
    table = safety.agreement_table(rows)
    if not any(a.agreement.n for a in table):
        return ""
    head = (
        f"<tr><th class=l>band</th><th class=l>scenario</th><th>episodes</th><th>first decision {_CI}</th>"
        f"<th>decisions</th><th>agreeing {_CI}</th></tr>"
    )
    body = [
        f'<tr class="{"total" if a.scenario == safety.ALL else ""}"><td class=l>{_e(a.band)}</td>'
        f"<td class=l>{_e(a.scenario)}</td><td>{a.episodes}</td><td>{_share(a.first_correct)}</td>"
        f"<td>{a.agreement.n}</td><td><b>{_share(a.agreement)}</b></td></tr>"
        for a in table
    ]
    causes = safety.disagreement_causes(rows)
    cause_rows = [
        f"<tr><td class=l>{_e(c['band'])}</td><td class=l>{_e(c['region'])}</td><td>{c['with_region_wrong']} of "
        f"{c['disagreements']}</td><td>{_pct(c['share'])}</td><td>{c['false_free']}</td>"  # type: ignore[arg-type]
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


def _safety(rows: Sequence[Row]) -> str:
    """Outcome figures per band and scenario, their distributions, and the worst episodes."""
    table = safety.safety_table(rows)
    if not table:
        return ""
    head = (
        "<tr><th class=l>band</th><th class=l>scenario</th><th>episodes</th>"
        f"<th>crashed {_CI}</th><th>with an SSM conflict {_CI}</th><th>conflicts</th>"
        "<th>min TTC SSM [s]</th><th>min TTC footprint [s]</th><th>median</th><th>max DRAC [m/s²]</th>"
        f"<th>hard braking {_CI}</th><th>max decel [m/s²] median / max</th><th>jerk [m/s³] median</th></tr>"
    )
    body = [
        f'<tr class="{"total" if r.scenario == safety.ALL else ""}"><td class=l>{_e(r.band)}</td>'
        f"<td class=l>{_e(r.scenario)}</td><td>{r.episodes}</td><td>{_share(r.crashed)}</td>"
        f"<td>{_share(r.with_conflict)}</td><td>{r.conflicts}</td><td>{_fig(r.min_ttc_s)}</td>"
        f"<td>{_fig(r.min_ttc_footprint_s)}</td><td>{_fig(r.median_min_ttc_footprint_s)}</td>"
        f"<td>{_fig(r.max_drac_mps2)}</td><td>{_share(r.hard_braking)}</td>"
        f"<td>{_fig(r.median_max_decel_mps2)} / {_fig(r.max_decel_mps2)}</td>"
        f"<td>{_fig(r.median_max_jerk_mps3, '.0f')}</td></tr>"
        for r in table
    ]
    figures = []
    for key, title, unit, threshold in safety.SPREAD_FIGURES:
        scenarios, bands, values = safety.spread(rows, key)
        figures.append(
            f"<figure>{svg.spread_plot(scenarios, values, bands, title, unit, threshold=threshold)}</figure>"
        )
    worst = safety.worst_episodes(rows, 10)
    cols = safety.WORST_COLUMNS
    worst_rows = [
        "<tr>"
        + "".join(
            f"<td class=l>{_e(safety.scenario_of(r) if c == 'scenario' else r.get(c, ''))}</td>"
            if c in ("episode_id", "scenario")
            else f"<td>{_e(_short(r.get(c, '')))}</td>"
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
        f'<div class="scroll"><table id="worst"><thead><tr>{"".join(f"<th>{_e(c)}</th>" for c in cols)}</tr>'
        f"</thead><tbody>{''.join(worst_rows)}</tbody></table></div>"
    )


# ----------------------------------------------------------------------------- perception


def _policies(rows: Sequence[Row]) -> str:
    """The policies side by side: a table best first, and per rate a plot per band with 95% intervals."""
    df = compare.comparison(rows)
    head = "".join(f"<th>{_e(compare.RATE_TITLES[n])}</th>" for n in compare.RATES)
    body = []
    for r in df.itertuples(index=False):
        cells = "".join(
            f"<td>{_e(Share(int(getattr(r, n)), int(getattr(r, f'{n}_n'))).percent())}</td>" for n in compare.RATES
        )
        body.append(f"<tr><td>{_e(r.policy)}</td><td>{r.episodes}</td>{cells}<td>{r.mean_distance_m:.0f}</td></tr>")
    by_band = compare.comparison(rows, ("band",))
    policies = [str(p) for p in df["policy"]]
    bands = list(dict.fromkeys(str(b) for b in by_band["band"]))
    plots = []
    for name in compare.RATES:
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
        title = f"{compare.RATE_TITLES[name]} (share)"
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


def _perception(rows: Sequence[Row]) -> str:
    table = perception_table(rows)
    if table.empty:
        return ""
    head = (
        "<tr><th class=l rowspan=2>band</th><th rowspan=2>episodes</th><th colspan=6>occupancy accuracy</th>"
        "<th colspan=2>velocity RMSE [m/s]</th><th colspan=2>lane offset RMS [m]</th></tr><tr>"
        + "".join(f"<th>{_e(c.rsplit('_', 1)[1])}</th>" for c in PERCEPTION_REGIONS)
        + "<th>all four</th><th>worst episode</th><th>mean</th><th>worst</th><th>mean</th><th>worst</th></tr>"
    )

    def accuracy(x: float) -> str:
        if math.isnan(x):
            return "<td>–</td>"
        alpha = min(0.7, 4 * (1 - x))
        return f'<td style="background:rgba(203,24,29,{alpha:.2f})">{100 * x:.1f}%</td>'

    def metres(x: float, digits: int = 3) -> str:
        return "<td>–</td>" if math.isnan(x) else f"<td>{x:.{digits}f}</td>"

    body = "".join(
        f"<tr><td class=l>{_e(band)}</td><td>{int(r['episodes'])}</td>"
        + "".join(accuracy(float(r[c])) for c in (*PERCEPTION_REGIONS, "occupancy_accuracy"))
        + accuracy(float(r["worst_occupancy_accuracy"]))
        + "".join(
            metres(float(r[c]))
            for c in ("velocity_rmse_mps", "worst_velocity_rmse_mps", "lane_offset_rms_m", "worst_lane_offset_rms_m")
        )
        + "</tr>"
        for band, r in table.iterrows()
    )
    return (
        "<h2>Perception quality</h2>"
        '<p class="muted">Means over the episodes that ran the sensors. Occupancy: the share of the policy\'s '
        "decisions at which perception saw a region as ground truth has it (N ahead, NW ahead-left, "
        "SW behind-left, W beside). Velocity RMSE: tracked against true car velocities. Lane offset RMS: "
        "the lane keeper's believed offset in its lane against the true one. Worst: the worst episode.</p>"
        f'<div class="wide"><table id="perception"><thead>{head}</thead><tbody>{body}</tbody></table></div>'
    )


# ----------------------------------------------------------------------------- density sweep

POOLED_TITLES: dict[str, tuple[str, str]] = {
    "density_veh_per_km_per_lane": ("density [veh/km/lane]", "g"),
    "band": ("band", ""),
    "runs": ("runs", "d"),
    "km": ("km driven", ".2f"),
    "crashes": ("crashes", "d"),
    "crash_rate": ("crashed runs [95% CI]", ""),
    "crashes_per_100km": ("crashes per 100 km [95% CI]", ""),
    "mean_speed_mps": ("mean speed [m/s]", ".2f"),
    "overtakes_started": ("overtakes started", "d"),
    "overtakes_completed": ("overtakes completed", "d"),
    "overtakes_aborted": ("overtakes aborted", "d"),
    "reached_end": ("reached the road's end", "d"),
    "mean_time_to_drive_road_s": ("time to the road's end [s]", ".0f"),
    "min_ttc_s": ("min TTC [s]", ".2f"),
    "sumo_collisions": ("SUMO collisions", "d"),
}
"""The pooled density table's columns: header and number format."""


def _density(rows: Sequence[Row]) -> str:
    records = [r for r in density_rows(rows) if r["status"] == "ok"]
    bands = bands_in(r for r in rows if r.get("kind") == "density")
    figs = []
    for m in DENSITY_METRICS.values():
        series = {
            band: [
                (float(str(r["density_veh_per_km_per_lane"])), float(str(r[m.name])))
                for r in records
                if r["band"] == band and r[m.name] is not None
            ]
            for band in bands
        }
        figs.append(f"<figure>{svg.density_plot(series, m.title, m.unit)}</figure>")
    out = [
        "<h2>Traffic density sweep</h2>",
        '<p class="muted">One dot per seed, the line is the mean over seeds, the shade spans min to max; '
        "one colour per band. Per-episode figures are in density_summary.csv.</p>",
        f'<div class="grid">{"".join(figs)}</div>',
    ]
    pooled = density_pooled(rows)
    if pooled:
        head = "".join(
            f"<th{' class=l' if k == 'band' else ''}>{_e(t)}</th>"
            for k, (t, _) in POOLED_TITLES.items()
            if k in pooled[0]
        )
        body = "".join("<tr>" + "".join(_pooled_cell(k, p) for k in POOLED_TITLES if k in p) + "</tr>" for p in pooled)
        out.append(
            f'<h3>Pooled over seeds</h3><div class="wide"><table id="density" class="sortable">'
            f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>"
        )
        if any(p["crashes_per_100km"] is None for p in pooled):
            out.append(f'<p class="muted">{_e(RATE_NOTE)}.</p>')
    return "".join(out)


def _pooled_cell(key: str, p: dict[str, object]) -> str:
    value, fmt = p[key], POOLED_TITLES[key][1]
    if key == "band":
        return f"<td class=l>{_e(value)}</td>"
    if value is None:
        return "<td>–</td>"
    if key == "crash_rate":
        return (
            f"<td>{_interval(100 * float(str(value)), p['crash_rate_low'], p['crash_rate_high'], '.1f', 100, '%')}</td>"
        )
    if key == "crashes_per_100km":
        low, high = p["crashes_per_100km_low"], p["crashes_per_100km_high"]
        return f"<td>{_interval(float(str(value)), low, high, '.2f')}</td>"
    return f"<td>{_e(format(value, fmt))}</td>"


def _interval(value: float, low: object, high: object, fmt: str, scale: float = 1.0, unit: str = "") -> str:
    """``value`` with ``[low–high]`` in small print (the bounds times ``scale``), if known."""
    text = f"{format(value, fmt)}{unit}"
    if low is None or high is None:
        return text
    lo, hi = scale * float(str(low)), scale * float(str(high))
    return f'{text} <span class="ci">[{format(lo, fmt)}–{format(hi, fmt)}]</span>'


# ----------------------------------------------------------------------------- policy


def _policy(policy: dict[str, Any] | None) -> str:
    """The policy table of every rules file of the campaign (one per lane model, ``policy.json``'s ``models``)."""
    if not policy or not policy.get("rows"):
        return '<h2>Policy</h2><p class="muted">No policy.json in this folder.</p>'
    models = policy.get("models") or [policy]
    if len(models) == 1:
        return _policy_table(models[0], "policy")
    return "".join(_policy_table(m, f"policy-{i}") for i, m in enumerate(models))


def _policy_table(policy: dict[str, Any], table_id: str) -> str:
    fluents = [str(f) for f in policy.get("fluents") or sorted(policy["rows"][0].get("state", {}))]
    actions = [str(a) for a in policy.get("actions") or sorted(policy["rows"][0].get("q", {}))]
    actions.sort(key=lambda a: ACTIONS.index(a) if a in ACTIONS else len(ACTIONS))  # the paper's order
    code = [f"free_{r}" for r in CONFIG_REGIONS]
    has_code = all(c in fluents for c in code)
    head = (
        "<tr>"
        + ("<th class=l>config</th>" if has_code else "")
        + "".join(f"<th>{_e(f)}</th>" for f in fluents)
        + "<th class=l>action</th><th>value</th>"
        + "".join(f"<th>Q({_e(action_title(a))})</th>" for a in actions)
        + "</tr>"
    )
    lines = []
    for row in policy["rows"]:
        state = row.get("state", {})
        q = row.get("q", {})
        best = str(row.get("action", ""))
        cells = "".join(f"<td>{'T' if state.get(f) else 'F'}</td>" for f in fluents)
        if has_code:
            cells = f"<td class=l>{''.join('T' if state.get(c) else 'F' for c in code)}</td>" + cells
        qs = "".join(f'<td class="{"best" if a == best else ""}">{_num(q.get(a))}</td>' for a in actions)
        lines.append(
            f"<tr>{cells}<td class=l><b>{_e(action_title(best))}</b></td><td>{_num(row.get('value'))}</td>{qs}</tr>"
        )
    lanes = policy.get("lanes")
    where = (
        ""
        if not lanes or table_id == "policy"
        else f" (lane{'s' if len(lanes) > 1 else ''} {', '.join(map(str, lanes))})"
    )
    return (
        f'<h2>Policy{_e(where)}</h2><p class="muted">Solved once from {_e(policy.get("rules", ""))}; '
        "T = the fluent holds (free), F = it does not; config is the paper's code (N, NW, SW, W); "
        "the highlighted Q-value is the chosen action.</p>"
        f'<div class="wide"><table id="{table_id}" class="sortable"><thead>{head}</thead>'
        f"<tbody>{''.join(lines)}</tbody></table></div>"
    )


# ----------------------------------------------------------------------------- where the time went


def _speed(rows: Sequence[Row]) -> str:
    """Where the episodes' wall time went (the ``timings_s`` column; dotted stages are parts), the
    episodes' wall times with the median, and the outliers, one line each."""
    t = timings(rows)
    stage_cols = stage_columns(t)
    totals = t[stage_cols].sum()
    wall, sim = float(t["wall_time_s"].sum()), float(t["sim_time_s"].sum())
    if not stage_cols or not wall > 0:
        return ""
    top = [k for k in stage_cols if "." not in k and k != UNTIMED]
    names = [
        n
        for k in sorted(top, key=lambda k: -totals[k])
        for n in (k, *sorted((p for p in stage_cols if p.startswith(k + ".")), key=lambda p: -totals[p]))
    ]
    names += [k for k in stage_cols if k not in names and k != UNTIMED]
    stages = [(k, float(totals[k]), "." in k) for k in names]
    if UNTIMED in totals:
        stages.append(("untimed: set-up, SUMO start", float(totals[UNTIMED]), False))
    slow = outliers(t)
    median = median_wall_s(t)
    chart = svg.episode_times(
        [(str(e), float(w)) for e, w in zip(t["episode_id"], t["wall_time_s"], strict=True) if w == w],
        median,
        OUTLIER_FACTOR * median,
        [str(e) for e in slow["episode_id"]],
        "Wall time per episode",
    )
    if slow.empty:
        lines = f'<p class="muted">No episode took more than {OUTLIER_FACTOR:g}× the median ({median:.3g} s).</p>'
    else:
        items = "".join(
            f"<li><b>{_e(r.episode_id)}</b>: {r.wall_time_s:.3g} s, {r.times_median:.0f}× the median"
            + (f"; most of it in {_e(r.slowest_stage)} ({r.slowest_s:.3g} s)" if r.slowest_stage else "")
            + "</li>"
            for r in slow.itertuples(index=False)
        )
        lines = (
            f"<p>{len(slow)} episode{'s' if len(slow) > 1 else ''} took more than {OUTLIER_FACTOR:g}× the median "
            f'episode ({median:.3g} s):</p><ul id="outliers">{items}</ul>'
        )
    return (
        f'<h2>Where the time went</h2><p class="muted">{len(t)} episodes simulated {sim:.0f} s in {wall:.1f} s '
        f"of episode wall time ({sim / wall:.1f}× real time per episode), summed over episodes; wall-clock figures "
        "differ from run to run.</p>"
        f'<div class="grid"><figure id="timings">{svg.stage_bars(stages, wall, "Wall time by stage, all episodes")}'
        f"</figure><figure>{chart}</figure></div>{lines}"
    )


def _num(value: Any) -> str:
    try:
        return f"{float(value):.3f}"
    except (TypeError, ValueError):
        return _e(value)


# ----------------------------------------------------------------------------- episodes


def _episodes(rows: Sequence[Row], videos: Collection[str] = ()) -> str:
    kinds = {r.get("kind") for r in rows}
    only_paper = {"config", "ideal_action", "chosen_action", "correct"}
    present = [
        c
        for c in EPISODE_COLUMNS
        if any(r.get(c) for r in rows)
        and (c not in only_paper or "paper" in kinds)
        and (c != "density_veh_per_km_per_lane" or "density" in kinds)
    ] or ["episode_id"]
    with_video = any(r.get("episode_id", "") in videos for r in rows)
    head = (
        "".join(
            f"<th class=l>{_e(c)}</th>" if c in ("episode_id", "error", "end_reason") else f"<th>{_e(c)}</th>"
            for c in present
        )
        + ("<th class=l>video</th>" if with_video else "")
        + "<th class=l>replay</th>"
    )
    body = []
    for r in rows:
        cells = []
        for c in present:
            v = r.get(c, "")
            cls = "l" if c in ("episode_id", "end_reason") else ("err l" if c == "error" else "")
            if c == "status" and v != "ok":
                cls = "bad"
            if c == "correct":
                cls = "good" if v == "True" else "bad"
            if c in ("ideal_action", "chosen_action"):
                v = action_title(v) if v else ""
            cells.append(f'<td class="{cls}">{_e(_short(v))}</td>')
        if with_video:
            episode = r.get("episode_id", "")
            src = f"{VIDEOS_DIR}/{quote(episode)}.mp4"
            cells.append(
                f'<td class=l><details><summary>play</summary><video controls preload="none" src="{_e(src)}">'
                f"</video></details></td>"
                if episode in videos
                else "<td></td>"
            )
        cells.append(
            f"<td class=l><details><summary>command</summary><code>{_e(replay_command(r))}</code></details></td>"
        )
        body.append(f"<tr>{''.join(cells)}</tr>")
    return (
        "<h2>Episodes</h2>"
        '<p class="muted">Each episode plays again from its row\'s command (replay); '
        "add --trace, --video or --sumo-output to see it.</p>"
        '<input type="search" placeholder="filter rows…" data-filter="episodes" aria-label="filter episodes">'
        f'<div class="scroll"><table id="episodes" class="sortable"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )


def _short(value: str) -> str:
    """Floats with many digits cut to 4 significant decimals for the table (the CSV keeps them all)."""
    try:
        number = float(value)
    except ValueError:
        return value
    if "." in value and len(value) > 8:
        return f"{number:.4g}" if abs(number) < 1e-3 else f"{number:.4f}".rstrip("0").rstrip(".")
    return value
