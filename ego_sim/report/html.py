"""``report.html``: one self-contained page (inline CSS, inline SVG, a few lines of inline JS).

It opens offline: nothing is fetched (videos, when a campaign recorded them, are files in the
campaign folder, linked by relative path: :mod:`ego_sim.report.episodes`). Every string that
comes from a spec, a CSV, or a JSON file goes through :func:`html.escape`
(:func:`ego_sim.report.cells.esc`). The page fits a 700 px window without scrolling sideways:
wide tables scroll inside their own box. The page's shell, its header, the paper campaign's and
the density sweep's sections and the policy are here; the other sections are in the modules of
their tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ego_sim.provenance import KEYS as PROVENANCE_KEYS
from ego_sim.report import compare, episodes, perception, safety, svg, sweep, timing
from ego_sim.report.cells import CI, pct, share_cell
from ego_sim.report.cells import esc as _e
from ego_sim.report.density import DENSITY_METRICS, density_pooled, density_rows
from ego_sim.report.stats import Share
from ego_sim.report.tables import (
    ACTIONS,
    OTHER,
    PAPER_CONFUSION,
    RATE_NOTE,
    PaperFigures,
    Row,
    action_title,
    bands_in,
    confusion,
    paper_figures,
)
from ego_sim.types import CONFIG_REGIONS

if TYPE_CHECKING:
    import pandas as pd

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


def render(
    rows: Sequence[Row],
    campaign: dict[str, Any],
    policy: dict[str, Any] | None,
    *,
    folder: Path | None = None,
    paper: PaperFigures | None = None,
) -> str:
    """The whole page. ``folder``: the campaign folder, where ``videos/<episode_id>.mp4`` are looked for;
    ``paper``: the rows' :func:`~ego_sim.report.tables.paper_figures`, when the caller has them."""
    name = str(campaign.get("name") or (rows[0].get("campaign") if rows else "") or "campaign")
    body = [_header(rows, campaign, name)]
    if any(r.get("kind") == "paper" for r in rows):
        body.append(_paper(rows, paper_figures(rows) if paper is None else paper))
    if any(r.get("kind") == "density" for r in rows):
        body.append(_density(rows))
    body.append(sweep.section(rows, campaign))
    body.append(safety.fidelity_section(rows))
    body.append(safety.safety_section(rows))
    if compare.has_policies(rows):
        body.append(compare.section(rows))
    body.append(perception.section(rows))
    body.append(_policy(policy))
    body.append(timing.section(rows))
    body.append(episodes.table(rows, episodes.videos_in(folder) if folder is not None else set()))
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(name)} — ego-sim report</title><style>{_CSS}</style></head>"
        f"<body><main>{''.join(body)}</main><script>{_JS}</script></body></html>\n"
    )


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


def _paper(rows: Sequence[Row], figures: PaperFigures) -> str:
    summaries = figures.bands
    head = (
        "<tr><th class=l>band</th><th>episodes</th><th>failed</th><th>correct</th>"
        f"<th>correct rate {CI}</th><th>paper rate</th><th>crashes</th>"
        f"<th>crashed episodes {CI}</th><th>crashes per 100 km {CI}</th><th>paper crashes</th></tr>"
    )
    body = []
    for s in summaries:
        kinds = ", ".join(f"{t} {n}" for t, n in s.crashes.items() if n)
        per_km = s.crashes_per_100km
        km = "–" if per_km is None else _interval(per_km[0], per_km[1], per_km[2], ".2f")
        body.append(
            f'<tr><td class=l>{_e(s.band)}</td><td>{s.episodes}</td><td class="{"bad" if s.failed else ""}">'
            f"{s.failed}</td><td>{s.correct if s.ok else '–'}</td><td><b>{share_cell(s.correct_share)}</b></td>"
            f"<td>{pct(s.paper_correct_rate)}</td>"
            f"<td><b>{s.crash_total if s.ok else '–'}</b>{f' ({_e(kinds)})' if kinds else ''}</td>"
            f"<td>{share_cell(s.crash_share)}</td><td>{km}</td>"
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
        _scenarios(figures.scenarios),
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


def _scenarios(table: pd.DataFrame) -> str:
    """Correct and crashed episodes per configuration and band, as a small heat-map (``table``: their
    :func:`~ego_sim.report.tables.scenario_table`)."""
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


def _num(value: Any) -> str:
    try:
        return f"{float(value):.3f}"
    except (TypeError, ValueError):
        return _e(value)
