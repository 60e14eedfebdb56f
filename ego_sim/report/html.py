"""``report.html``: one self-contained page (inline CSS, inline SVG, a few lines of inline JS).

It opens offline: nothing is fetched. Every string that comes from a spec, a CSV or
``policy.json`` goes through :func:`html.escape` (:func:`_e`).
"""

from __future__ import annotations

from collections.abc import Sequence
from html import escape
from typing import Any

from ego_sim.report import svg
from ego_sim.report.tables import (
    ACTIONS,
    DENSITY_METRICS,
    OTHER,
    PAPER_CONFUSION,
    Row,
    action_title,
    band_summaries,
    bands_in,
    confusion,
    crash_types_in,
    density_pooled,
    density_rows,
)


def _e(value: object) -> str:
    return escape("" if value is None else str(value), quote=True)


_CSS = """
:root{--fg:#1b1f24;--muted:#5b6570;--line:#dde1e6;--bg:#fff;--accent:#2166ac}
*{box-sizing:border-box}
body{margin:0;font:14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;color:var(--fg);background:#f6f7f9}
main{max-width:1240px;margin:0 auto;padding:18px 22px 60px;background:var(--bg)}
h1{font-size:22px;margin:4px 0 2px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid var(--line);
padding-bottom:4px}h3{font-size:14px;margin:14px 0 6px}
.muted{color:var(--muted)}.facts{display:flex;flex-wrap:wrap;gap:6px 18px;margin:8px 0 4px;padding:0}
.facts li{list-style:none}.facts b{font-weight:600}
.grid{display:flex;flex-wrap:wrap;gap:14px 22px;align-items:flex-start}
figure{margin:0}figcaption{font-size:12px;color:var(--muted);text-align:center}
table{border-collapse:collapse;font-size:13px}th,td{padding:3px 8px;border-bottom:1px solid var(--line);
text-align:right;white-space:nowrap}th{background:#f0f2f5;font-weight:600;position:sticky;top:0}
td.l,th.l{text-align:left}.best{background:#e3eefa;font-weight:600}
.bad{color:#b2182b;font-weight:600}.good{color:#1a7f37}
.scroll{max-height:560px;overflow:auto;border:1px solid var(--line)}.wide{overflow-x:auto}
table.sortable th{cursor:pointer;user-select:none}table.sortable th[aria-sort=ascending]::after{content:" ▲"}
table.sortable th[aria-sort=descending]::after{content:" ▼"}
input[type=search]{padding:4px 8px;margin:6px 0;width:320px;max-width:100%}
svg{max-width:100%;height:auto}.err{white-space:normal;max-width:420px;text-align:left}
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


def render(rows: Sequence[Row], campaign: dict[str, Any], policy: dict[str, Any] | None) -> str:
    """The whole page."""
    name = str(campaign.get("name") or (rows[0].get("campaign") if rows else "") or "campaign")
    body = [_header(rows, campaign, name)]
    if any(r.get("kind") == "paper" for r in rows):
        body.append(_paper(rows))
    if any(r.get("kind") == "density" for r in rows):
        body.append(_density(rows))
    body.append(_policy(policy))
    body.append(_speed(rows))
    body.append(_episodes(rows))
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(name)} — ego-sim report</title><style>{_CSS}</style></head>"
        f"<body><main>{''.join(body)}</main><script>{_JS}</script></body></html>\n"
    )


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
    return f'<h1>Campaign {_e(name)}</h1>{desc}<ul class="facts">{items}</ul>'


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}%"


def _paper(rows: Sequence[Row]) -> str:
    summaries = band_summaries(rows)
    types = crash_types_in(r for r in rows if r.get("kind") == "paper")
    head = (
        "<tr><th class=l>band</th><th>episodes</th><th>failed</th><th>correct</th><th>correct rate</th>"
        "<th>paper</th><th>crashes</th>" + "".join(f"<th>{_e(t)}</th>" for t in types) + "<th>paper</th></tr>"
    )
    body = "".join(
        f'<tr><td class=l>{_e(s.band)}</td><td>{s.episodes}</td><td class="{"bad" if s.failed else ""}">{s.failed}'
        f"</td><td>{s.correct}</td><td><b>{_pct(s.correct_rate)}</b></td><td>{_pct(s.paper_correct_rate)}</td>"
        f"<td><b>{s.crash_total}</b></td>"
        + "".join(f"<td>{s.crashes[t]}</td>" for t in types)
        + f"<td>{_e(s.paper_crashes if s.paper_crashes is not None else '–')}</td></tr>"
        for s in summaries
    )
    out = [
        "<h2>Behavior selection against the paper</h2>",
        '<p class="muted">Correct = the behavior the car committed to equals Table 1\'s ideal action. '
        "The paper ran 160 episodes per band (Sect. 5: 92.5% slow, 88.1% fast; 4 and 7 crashes).</p>",
        f'<table id="bands"><thead>{head}</thead><tbody>{body}</tbody></table>',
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
    values = {(s.band, t): float(s.crashes[t]) for s in summaries for t in types}
    reference = {s.band: float(s.paper_crashes) for s in summaries if s.paper_crashes is not None}
    rates = {(s.band, "ours"): round(100 * (s.correct_rate or 0.0), 1) for s in summaries}
    rates.update({(s.band, "paper"): 100 * s.paper_correct_rate for s in summaries if s.paper_correct_rate})
    series = ["ours", "paper"] if any(s.paper_correct_rate for s in summaries) else ["ours"]
    out.append('<h3>Correct rate and crashes by band</h3><div class="grid">')
    out.append(f"<figure>{svg.grouped_bars([s.band for s in summaries], series, rates, 'correct [%]')}</figure>")
    out.append(
        f"<figure>{svg.grouped_bars([s.band for s in summaries], types, values, 'ego crashes', reference=reference)}"
        "</figure>"
    )
    out.append("</div>")
    return "".join(out)


def _density(rows: Sequence[Row]) -> str:
    records = [r for r in density_rows(rows) if r["status"] == "ok"]
    out = [
        "<h2>Traffic density sweep</h2>",
        '<p class="muted">One dot per seed, the line is the mean over seeds, the band spans min to max. '
        "Per-episode figures are in density_summary.csv.</p>",
    ]
    bands = bands_in(rows_ for rows_ in rows if rows_.get("kind") == "density")
    for band in bands:
        mine = [r for r in records if r["band"] == band]
        figs = []
        for m in DENSITY_METRICS.values():
            pts = [
                (float(str(r["density_veh_per_km_per_lane"])), float(str(r[m.name])))
                for r in mine
                if r[m.name] is not None
            ]
            figs.append(f"<figure>{svg.spread_plot(pts, m.title, m.unit, series=band)}</figure>")
        out.append(f'<h3>{_e(band)} band</h3><div class="grid">{"".join(figs)}</div>')
    pooled = density_pooled(rows)
    if pooled:
        head = "".join(f"<th>{_e(k)}</th>" for k in pooled[0])
        body = "".join(
            "<tr>" + "".join(f"<td>{_e(_short(str(v)) if v is not None else '–')}</td>" for v in p.values()) + "</tr>"
            for p in pooled
        )
        out.append(
            f'<h3>Pooled over seeds</h3><div class="wide"><table id="density" class="sortable">'
            f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>"
        )
    return "".join(out)


def _policy(policy: dict[str, Any] | None) -> str:
    if not policy or not policy.get("rows"):
        return '<h2>Policy</h2><p class="muted">No policy.json in this folder.</p>'
    fluents = [str(f) for f in policy.get("fluents") or sorted(policy["rows"][0].get("state", {}))]
    actions = [str(a) for a in policy.get("actions") or sorted(policy["rows"][0].get("q", {}))]
    actions.sort(key=lambda a: ACTIONS.index(a) if a in ACTIONS else len(ACTIONS))  # the paper's order
    code = [f"free_{r}" for r in ("N", "NW", "SW", "W")]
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
    return (
        f'<h2>Policy</h2><p class="muted">Solved once from {_e(policy.get("rules", ""))}; '
        "T = free, F = occupied; config is the paper's code (N, NW, SW, W); "
        "the highlighted Q-value is the chosen action.</p>"
        f'<table id="policy" class="sortable"><thead>{head}</thead><tbody>{"".join(lines)}</tbody></table>'
    )


def _speed(rows: Sequence[Row]) -> str:
    """Where the episodes' wall time went, from the ``timings_s`` column (dotted stages are parts)."""
    stages: dict[str, float] = {}
    for r in rows:
        for item in filter(None, (r.get("timings_s") or "").split(";")):
            name, _, value = item.partition("=")
            try:
                stages[name] = stages.get(name, 0.0) + float(value)
            except ValueError:
                continue
    wall = sum(float(r.get("wall_time_s") or 0.0) for r in rows)
    sim = sum(float(r.get("sim_time_s") or 0.0) for r in rows)
    if not stages or wall <= 0:
        return ""
    top = sum(v for k, v in stages.items() if "." not in k)
    order = sorted((k for k in stages if "." not in k), key=lambda k: -stages[k])
    names = [
        n for k in order for n in (k, *sorted((p for p in stages if p.startswith(k + ".")), key=lambda p: -stages[p]))
    ]
    names += [k for k in stages if k not in names]
    body = "".join(
        f"<tr><td class=l>{'&nbsp;&nbsp;' if '.' in k else ''}{_e(k)}</td><td>{stages[k]:.1f}</td>"
        f"<td>{100 * stages[k] / wall:.1f}%</td></tr>"
        for k in names
    )
    rest = wall - top
    body += (
        f"<tr><td class=l>(untimed: set-up, SUMO start, ...)</td><td>{rest:.1f}</td>"
        f"<td>{100 * rest / wall:.1f}%</td></tr>"
    )
    return (
        f'<h2>Where the time went</h2><p class="muted">{len(rows)} episodes simulated {sim:.0f} s in {wall:.1f} s '
        f"of episode wall time ({sim / wall:.1f}× real time per episode), summed over episodes; wall-clock figures "
        "differ from run to run.</p>"
        f'<table id="timings"><thead><tr><th class=l>stage</th><th>wall [s]</th><th>share</th></tr></thead>'
        f"<tbody>{body}</tbody></table>"
    )


def _num(value: Any) -> str:
    try:
        return f"{float(value):.3f}"
    except (TypeError, ValueError):
        return _e(value)


def _episodes(rows: Sequence[Row]) -> str:
    kinds = {r.get("kind") for r in rows}
    only_paper = {"config", "ideal_action", "chosen_action", "correct"}
    present = [
        c
        for c in EPISODE_COLUMNS
        if any(r.get(c) for r in rows)
        and (c not in only_paper or "paper" in kinds)
        and (c != "density_veh_per_km_per_lane" or "density" in kinds)
    ] or ["episode_id"]
    head = "".join(
        f"<th class=l>{_e(c)}</th>" if c in ("episode_id", "error", "end_reason") else f"<th>{_e(c)}</th>"
        for c in present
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
        body.append(f"<tr>{''.join(cells)}</tr>")
    return (
        "<h2>Episodes</h2>"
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
