"""Small inline SVG charts drawn in Python: heat-maps, grouped bars, metrics against density,
where the time went.

Every chart is at most :data:`MAX_WIDTH` px wide and scales down with the page (the CSS gives
``svg`` a ``max-width`` of 100 %). Every text that reaches the SVG goes through
:func:`html.escape`. Axes use :func:`nice_ticks`: steps of 1, 2, 2.5 or 5 times a power of ten.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from html import escape

_FONT = 'font-family="system-ui, sans-serif"'
MAX_WIDTH = 660
"""Widest chart [px]: fits a 700 px window with the page's margins."""

PALETTE = ("#2166ac", "#d6604d", "#4d9221", "#8073ac", "#e08214", "#35978f")


def _t(
    x: float, y: float, text: str, *, size: int = 12, anchor: str = "middle", weight: str = "normal", fill: str = "#222"
) -> str:
    return (
        f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" '
        f'font-weight="{weight}" fill="{fill}">{escape(text)}</text>'
    )


def _open(kind: str, width: float, height: float, title: str) -> list[str]:
    return [
        f'<svg class="chart {kind}" role="img" viewBox="0 0 {width:.0f} {height:.0f}" width="{width:.0f}" '
        f'height="{height:.0f}" {_FONT} xmlns="http://www.w3.org/2000/svg">',
        f"<title>{escape(title)}</title>",
    ]


def _vertical(x: float, y: float, text: str, *, size: int = 10, fill: str = "#555") -> str:
    """A text rotated to read bottom-up (a y axis title)."""
    return _t(x, y, text, size=size, fill=fill).replace("<text ", f'<text transform="rotate(-90 {x:.1f} {y:.1f})" ', 1)


# ----------------------------------------------------------------------------- axes


def nice_ticks(lo: float, hi: float, target: int = 5) -> list[float]:
    """Round ticks covering ``lo..hi``: about ``target`` steps of 1, 2, 2.5 or 5 x 10^k."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"ticks need a finite range, got {lo}..{hi}")
    lo, hi = min(lo, hi), max(lo, hi)
    if hi == lo:
        pad = abs(lo) * 0.1 or 1.0
        lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / max(target, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw * (1 - 1e-9))
    start, end = math.floor(lo / step + 1e-9) * step, math.ceil(hi / step - 1e-9) * step
    return [_clean(start + i * step) for i in range(round((end - start) / step) + 1)]


def value_ticks(values: Sequence[float], target: int = 5, *, integer: bool = False) -> list[float]:
    """Ticks for data on a value axis: from 0 when the data come near it or are all one value
    (all zero: 0 to 1), else around the data. ``integer``: counts, so no step below 1."""
    lo, hi = min(values), max(values)
    if 0 <= lo <= 0.25 * hi or 0 < lo == hi:
        lo = 0.0
    if lo == hi == 0:
        hi = 1.0
    ticks = nice_ticks(lo, hi, target)
    if integer and ticks[1] - ticks[0] < 1:
        ticks = [float(t) for t in range(math.floor(ticks[0]), max(math.ceil(ticks[-1]), math.floor(ticks[0]) + 1) + 1)]
    return ticks


def log_ticks(lo: float, hi: float) -> list[float]:
    """Ticks covering ``lo..hi`` (both > 0) for a logarithmic axis: 1, 2, 5 x 10^k over a little
    more than a decade, 1 and 3 x 10^k up to three decades, powers of ten beyond."""
    span = math.log10(hi / lo)
    steps = (1, 2, 5) if span <= 1.3 else (1, 3) if span <= 3 else (1,)
    decades = range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
    ticks = [_clean(m * 10.0**k) for k in decades for m in steps]
    inside = [t for t in ticks if lo <= t <= hi]
    below = [] if inside and inside[0] == lo else [t for t in ticks if t < lo][-1:]
    above = [] if inside and inside[-1] == hi else [t for t in ticks if t > hi][:1]
    return below + inside + above


def _clean(x: float) -> float:
    """``0.30000000000000004`` -> ``0.3``; keeps ticks printable with ``:g``."""
    return float(f"{x:.12g}")


def _fmt(x: float) -> str:
    return f"{x:g}"


# ----------------------------------------------------------------------------- heat-maps


def heatmap(counts: Sequence[Sequence[int]], rows: Sequence[str], cols: Sequence[str], title: str) -> str:
    """Counts with rows = ideal action, columns = chosen action; diagonal shaded blue, errors red."""
    cw, ch, left, top = 92, 36, 112, 48
    width, height = left + cw * len(cols) + 8, top + ch * len(rows) + 30
    parts = [*_open("heatmap", width, height, title), _t(width / 2, 16, title, size=13, weight="bold")]
    for j, c in enumerate(cols):
        parts.append(_t(left + cw * j + cw / 2, top - 8, c, size=11))
    for i, r in enumerate(rows):
        total = sum(counts[i]) or 1
        parts.append(_t(left - 6, top + ch * i + ch / 2 + 4, r, size=11, anchor="end"))
        for j, n in enumerate(counts[i]):
            share = n / total
            hue = "33,102,172" if i == j else "203,24,29"
            alpha = 0.08 + 0.85 * share if n else 0.0
            x, y = left + cw * j, top + ch * i
            parts.append(
                f'<rect x="{x}" y="{y}" width="{cw - 2}" height="{ch - 2}" rx="3" '
                f'fill="rgba({hue},{alpha:.3f})" stroke="#ccc"><title>{escape(r)} → {escape(cols[j])}: '
                f"{n}</title></rect>"
            )
            parts.append(
                _t(
                    x + cw / 2 - 1,
                    y + ch / 2 + 4,
                    str(n),
                    size=13,
                    fill="#fff" if alpha > 0.55 else "#222",
                    weight="bold" if i == j else "normal",
                )
            )
    parts.append(_t(left + cw * len(cols) / 2, height - 8, "chosen action →", size=10, fill="#666"))
    parts.append("</svg>")
    return "".join(parts)


Cell = tuple[float | None, str, str]
"""A grid cell: (how bad, 0..1, or None for no data; its text; its tooltip)."""


def rate_grid(
    rows: Sequence[str],
    groups: Sequence[tuple[str, Sequence[str]]],
    cells: Mapping[tuple[str, str, str], Cell],
    title: str,
    *,
    row_title: str = "",
) -> str:
    """A small heat-map of rates: one row per ``rows`` item, columns grouped (``groups``: a title
    and its columns). ``cells[(row, group, column)]`` gives the cell; the redder, the worse."""
    cw, ch, top = 74, 26, 62
    left = max(90, 8 * max((len(r) for r in rows), default=0) + 16)
    n_cols = sum(len(cols) for _, cols in groups)
    gap = 10
    width = min(MAX_WIDTH, left + n_cols * cw + gap * (len(groups) - 1) + 8)
    height = top + ch * len(rows) + 8
    parts = [*_open("grid", width, height, title), _t(8, 16, title, size=13, weight="bold", anchor="start")]
    if row_title:
        parts.append(_t(left - 6, top - 8, row_title, size=10, anchor="end", fill="#555"))
    x = float(left)
    for group, cols in groups:
        parts.append(_t(x + cw * len(cols) / 2, top - 24, group, size=12, weight="bold"))
        for col in cols:
            parts.append(_t(x + cw / 2, top - 8, col, size=11, fill="#555"))
            for i, row in enumerate(rows):
                bad, text, tip = cells.get((row, group, col), (None, "", ""))
                y = top + ch * i
                fill = "#f2f2f2" if bad is None else f"rgba(203,24,29,{0.04 + 0.86 * bad:.3f})"
                dark = bad is not None and bad > 0.55
                parts.append(
                    f'<rect x="{x:.1f}" y="{y}" width="{cw - 2}" height="{ch - 2}" rx="2" fill="{fill}" '
                    f'stroke="#ddd"><title>{escape(tip)}</title></rect>'
                )
                parts.append(_t(x + cw / 2 - 1, y + ch / 2 + 4, text, size=12, fill="#fff" if dark else "#222"))
            x += cw
        x += gap
    for i, row in enumerate(rows):
        parts.append(_t(left - 6, top + ch * i + ch / 2 + 4, row, size=12, anchor="end"))
    parts.append("</svg>")
    return "".join(parts)


# ----------------------------------------------------------------------------- bars


def grouped_bars(
    groups: Sequence[str],
    series: Sequence[str],
    values: Mapping[tuple[str, str], float | None],
    title: str,
    *,
    reference: Mapping[str, float] | None = None,
    intervals: Mapping[tuple[str, str], tuple[float, float]] | None = None,
) -> str:
    """Bars of ``values[(group, series)]``; None draws "–" (no data, not a zero). ``reference[group]``
    draws a dashed mark (the paper's figure); ``intervals`` a whisker from low to high."""
    bw, gap, left, top, plot_h, legend_w = 26, 28, 44, 34, 150, 130
    n = max(1, len(series))
    width = left + len(groups) * (n * bw + gap) + legend_w
    height = top + plot_h + 40
    known = [v for v in values.values() if v is not None]
    highs = [hi for _, hi in (intervals or {}).values()]
    ticks = nice_ticks(0.0, max([*known, *highs, *(reference or {}).values(), 1.0]), 4)
    scale = plot_h / ticks[-1]
    parts = [*_open("bars", width, height, title), _t(width / 2, 16, title, size=13, weight="bold")]
    for tick in ticks:
        y = top + plot_h - tick * scale
        parts.append(f'<line x1="{left}" x2="{width - legend_w}" y1="{y:.1f}" y2="{y:.1f}" stroke="#eee"/>')
        parts.append(_t(left - 4, y + 4, _fmt(tick), size=10, anchor="end"))
    for g, group in enumerate(groups):
        x0 = left + g * (n * bw + gap) + gap / 2
        for s, name in enumerate(series):
            v = values.get((group, name))
            x = x0 + s * bw
            if v is None:
                parts.append(_t(x + bw / 2 - 1, top + plot_h - 4, "–", size=13, fill="#888"))
                continue
            h = v * scale
            parts.append(
                f'<rect x="{x:.1f}" y="{top + plot_h - h:.1f}" width="{bw - 3}" height="{h:.1f}" '
                f'fill="{PALETTE[s % len(PALETTE)]}"><title>{escape(group)}, {escape(name)}: {v:g}'
                f"</title></rect>"
            )
            label_y = top + plot_h - h - 3
            if intervals and (group, name) in intervals:
                lo, hi = intervals[(group, name)]
                xm, y_lo, y_hi = x + bw / 2 - 1.5, top + plot_h - lo * scale, top + plot_h - hi * scale
                parts.append(
                    f'<path d="M{xm - 4:.1f},{y_lo:.1f}h8M{xm:.1f},{y_lo:.1f}V{y_hi:.1f}M{xm - 4:.1f},{y_hi:.1f}h8" '
                    f'stroke="#222" stroke-width="1.2" fill="none"><title>95% interval {lo:g}–{hi:g}</title></path>'
                )
                label_y = min(label_y, y_hi - 3)
            parts.append(_t(x + bw / 2 - 1, label_y, f"{v:g}", size=10))
        if reference and group in reference:
            y = top + plot_h - reference[group] * scale
            parts.append(
                f'<line x1="{x0 - 4:.1f}" x2="{x0 + n * bw + 1:.1f}" y1="{y:.1f}" y2="{y:.1f}" '
                f'stroke="#000" stroke-dasharray="4 3"><title>paper: {reference[group]:g}</title></line>'
            )
        parts.append(_t(x0 + n * bw / 2, top + plot_h + 16, group, size=11))
    lx = width - legend_w + 10
    for s, name in enumerate(series):
        parts.append(f'<rect x="{lx}" y="{top + s * 18}" width="12" height="12" fill="{PALETTE[s % len(PALETTE)]}"/>')
        parts.append(_t(lx + 18, top + s * 18 + 10, name, size=11, anchor="start"))
    y = top + len(series) * 18 + 6
    if reference:
        parts.append(f'<line x1="{lx}" x2="{lx + 12}" y1="{y}" y2="{y}" stroke="#000" stroke-dasharray="4 3"/>')
        parts.append(_t(lx + 18, y + 4, "paper (total)", size=11, anchor="start"))
        y += 18
    if intervals:
        parts.append(f'<path d="M{lx + 2},{y - 5}h8M{lx + 6},{y - 5}V{y + 5}M{lx + 2},{y + 5}h8" stroke="#222"/>')
        parts.append(_t(lx + 18, y + 4, "95% interval", size=11, anchor="start"))
    parts.append("</svg>")
    return "".join(parts)


def stage_bars(stages: Sequence[tuple[str, float, bool]], total_s: float, title: str) -> str:
    """Horizontal bars: each stage's wall time [s] and its share of ``total_s``. ``stages``:
    (name, seconds, whether it is a part of the stage above it, drawn indented and lighter)."""
    row_h, left, top, right = 20, 190, 28, 110
    width = MAX_WIDTH
    height = top + row_h * len(stages) + 8
    longest = max([s for _, s, _ in stages] + [1e-12])
    bar_w = width - left - right
    parts = [*_open("stages", width, height, title), _t(8, 16, title, size=13, weight="bold", anchor="start")]
    for i, (name, seconds, part) in enumerate(stages):
        y = top + i * row_h
        label = "  " + name.split(".", 1)[-1] if part else name
        parts.append(_t(left - 8, y + 13, label, size=11, anchor="end", fill="#555" if part else "#222"))
        w = bar_w * seconds / longest
        share = seconds / total_s if total_s > 0 else 0.0
        parts.append(
            f'<rect x="{left}" y="{y + 3}" width="{w:.1f}" height="{row_h - 6}" '
            f'fill="{"#92c5de" if part else PALETTE[0]}"><title>{escape(name)}: {seconds:.2f} s</title></rect>'
        )
        parts.append(_t(left + w + 6, y + 13, f"{seconds:.1f} s  {100 * share:.1f}%", size=10, anchor="start"))
    parts.append("</svg>")
    return "".join(parts)


# ----------------------------------------------------------------------------- points


def density_plot(series: Mapping[str, Sequence[tuple[float, float]]], title: str, unit: str) -> str:
    """Values against density, one colour per series (band): a dot per seed, the mean over seeds
    as a line, min..max shaded. Axes from :func:`nice_ticks`; whole-number ticks for ``unit`` "count"."""
    width, height, left, right, top, bottom = 320, 220, 50, 12, 30, 38
    legend_h = 16 if len(series) > 1 else 0
    top += legend_h
    height += legend_h
    pw, ph = width - left - right, height - top - bottom
    parts = [*_open("spread", width, height, title), _t(width / 2, 15, title, size=12, weight="bold")]
    points = [p for pts in series.values() for p in pts]
    if not points:
        parts.append(_t(width / 2, height / 2, "no data", size=12, fill="#888"))
        parts.append("</svg>")
        return "".join(parts)
    xs = sorted({x for x, _ in points})
    x_ticks = nice_ticks(xs[0], xs[-1], 5) if len(xs) > 1 else [xs[0] - 1, xs[0], xs[0] + 1]
    y_ticks = value_ticks([y for _, y in points], 4, integer=unit == "count")
    x_lo, x_hi, y_lo, y_hi = x_ticks[0], x_ticks[-1], y_ticks[0], y_ticks[-1]

    def px(x: float) -> float:
        return left + (x - x_lo) / (x_hi - x_lo) * pw

    def py(y: float) -> float:
        return top + ph - (y - y_lo) / (y_hi - y_lo) * ph

    for tick in y_ticks:
        parts.append(f'<line x1="{left}" x2="{width - right}" y1="{py(tick):.1f}" y2="{py(tick):.1f}" stroke="#eee"/>')
        parts.append(_t(left - 4, py(tick) + 4, _fmt(tick), size=10, anchor="end"))
    for tick in x_ticks:
        parts.append(
            f'<line x1="{px(tick):.1f}" x2="{px(tick):.1f}" y1="{top + ph}" y2="{top + ph + 4}" stroke="#999"/>'
        )
        parts.append(_t(px(tick), top + ph + 15, _fmt(tick), size=10))
    parts.append(_t(left + pw / 2, height - 6, "density [veh/km/lane]", size=10, fill="#555"))
    parts.append(_vertical(12, top + ph / 2, unit))
    for s, (name, pts) in enumerate(series.items()):
        colour = PALETTE[s % len(PALETTE)]
        if legend_h:
            lx = left + s * 80
            parts.append(f'<rect x="{lx}" y="{top - legend_h - 2}" width="10" height="10" fill="{colour}"/>')
            parts.append(_t(lx + 14, top - legend_h + 7, name, size=10, anchor="start"))
        groups: dict[float, list[float]] = {}
        for x, y in sorted(pts):
            groups.setdefault(x, []).append(y)
        if not groups:
            continue
        upper = " ".join(f"{px(x):.1f},{py(max(v)):.1f}" for x, v in groups.items())
        lower = " ".join(f"{px(x):.1f},{py(min(v)):.1f}" for x, v in reversed(list(groups.items())))
        parts.append(f'<polygon points="{upper} {lower}" fill="{colour}" fill-opacity="0.13" stroke="none"/>')
        mean = " ".join(f"{px(x):.1f},{py(sum(v) / len(v)):.1f}" for x, v in groups.items())
        parts.append(f'<polyline points="{mean}" fill="none" stroke="{colour}" stroke-width="2"/>')
        for x, y in pts:
            parts.append(
                f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="3" fill="{colour}" fill-opacity="0.65">'
                f"<title>{escape(name)} {x:g} veh/km/lane: {y:.4g} {escape(unit)}</title></circle>"
            )
    parts.append("</svg>")
    return "".join(parts)


def episode_times(
    times: Sequence[tuple[str, float]], median_s: float, threshold_s: float, flagged: Sequence[str], title: str
) -> str:
    """Each episode's wall time [s], slowest last: the median and the outlier threshold as lines,
    the median episode ringed, flagged episodes red. Logarithmic when the times span > 20x; the
    threshold line only where an episode comes near it."""
    width, height, left, right, top, bottom = MAX_WIDTH, 200, 56, 120, 28, 30
    pw, ph = width - left - right, height - top - bottom
    parts = [*_open("times", width, height, title), _t(8, 16, title, size=13, weight="bold", anchor="start")]
    ordered = sorted((t for t in times if t[1] > 0), key=lambda t: t[1])  # an episode that never ran has no time
    values = [s for _, s in ordered]
    if not values:
        parts.append(_t(width / 2, height / 2, "no timings", size=12, fill="#888"))
        parts.append("</svg>")
        return "".join(parts)
    lo, hi = min(values), max(values)
    log = hi / lo > 20
    ticks = log_ticks(lo, hi) if log else value_ticks([lo, hi], 4)
    t_lo, t_hi = ticks[0], ticks[-1]

    def py(v: float) -> float:
        v = max(v, t_lo)
        frac = math.log(v / t_lo) / math.log(t_hi / t_lo) if log else (v - t_lo) / (t_hi - t_lo)
        return top + ph - frac * ph

    def px(i: int) -> float:
        return left + (i + 0.5) / len(ordered) * pw

    for tick in ticks:
        parts.append(f'<line x1="{left}" x2="{left + pw}" y1="{py(tick):.1f}" y2="{py(tick):.1f}" stroke="#eee"/>')
        parts.append(_t(left - 4, py(tick) + 4, _fmt(tick), size=10, anchor="end"))
    parts.append(_vertical(12, top + ph / 2, "wall time [s]" + (" (log)" if log else "")))
    parts.append(_t(left + pw / 2, height - 8, f"{len(ordered)} episodes, fastest to slowest", size=10, fill="#555"))
    for value, label, dash in ((median_s, f"median {median_s:.3g} s", "5 3"), (threshold_s, "outliers above", "2 3")):
        if value > t_hi:  # no episode reaches the threshold: no line above the plot
            continue
        y = py(value)
        parts.append(
            f'<line x1="{left}" x2="{left + pw}" y1="{y:.1f}" y2="{y:.1f}" stroke="#555" stroke-dasharray="{dash}"/>'
        )
        parts.append(_t(left + pw + 6, y + 4, label, size=10, anchor="start", fill="#555"))
    median_i = (len(ordered) - 1) // 2
    bad = set(flagged)
    for i, (name, seconds) in enumerate(ordered):
        colour = "#b2182b" if name in bad else PALETTE[0]
        ring = ' stroke="#000" stroke-width="1.5"' if i == median_i else ""
        note = ", the median episode" if i == median_i else (", an outlier" if name in bad else "")
        parts.append(
            f'<circle cx="{px(i):.1f}" cy="{py(seconds):.1f}" r="{4 if i == median_i else 3}" fill="{colour}"'
            f"{ring}><title>{escape(name)}: {seconds:.3g} s{note}</title></circle>"
        )
    parts.append("</svg>")
    return "".join(parts)


def spread_plot(
    groups: Sequence[str],
    values: Mapping[tuple[str, str], Sequence[float]],
    series: Sequence[str],
    title: str,
    unit: str,
    *,
    threshold: float | None = None,
    threshold_label: str = "",
) -> str:
    """The distribution of one figure per group (a row each) and series (a colour each, a band):
    a dot per episode, a bar at the median, ``values[(group, series)]``. Episodes without the
    figure are left out (the row says how many had it). ``threshold`` draws a dashed line."""
    row_h = 16 * max(1, len(series)) + 8
    left = max(90, 7 * max((len(g) for g in groups), default=0) + 20)
    width, right, top, bottom = MAX_WIDTH, 70, 30 + (16 if len(series) > 1 else 0), 34
    height = top + row_h * max(1, len(groups)) + bottom
    pw = width - left - right
    parts = [*_open("distribution", width, height, title), _t(8, 16, title, size=13, weight="bold", anchor="start")]
    known = [v for vs in values.values() for v in vs if math.isfinite(v)]
    if not known:
        parts.append(_t(width / 2, height / 2, "no data", size=12, fill="#888"))
        parts.append("</svg>")
        return "".join(parts)
    ticks = value_ticks([*known, *([threshold] if threshold is not None else [])], 5)
    lo, hi = ticks[0], ticks[-1]

    def px(v: float) -> float:
        return left + (min(max(v, lo), hi) - lo) / (hi - lo) * pw

    bottom_y = top + row_h * len(groups)
    for tick in ticks:
        parts.append(f'<line x1="{px(tick):.1f}" x2="{px(tick):.1f}" y1="{top}" y2="{bottom_y}" stroke="#eee"/>')
        parts.append(_t(px(tick), bottom_y + 14, _fmt(tick), size=10))
    parts.append(_t(left + pw / 2, height - 6, unit, size=10, fill="#555"))
    if threshold is not None:
        x = px(threshold)
        parts.append(
            f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{top}" y2="{bottom_y}" stroke="#b2182b" stroke-dasharray="4 3"/>'
        )
        parts.append(_t(x, top - 4, threshold_label or _fmt(threshold), size=10, fill="#b2182b"))
    if len(series) > 1:
        for s, name in enumerate(series):
            lx = left + s * 80
            parts.append(f'<rect x="{lx}" y="22" width="10" height="10" fill="{PALETTE[s % len(PALETTE)]}"/>')
            parts.append(_t(lx + 14, 31, name, size=10, anchor="start"))
    for i, group in enumerate(groups):
        y0 = top + row_h * i
        if i:
            parts.append(f'<line x1="{left}" x2="{left + pw}" y1="{y0}" y2="{y0}" stroke="#f3f3f3"/>')
        parts.append(_t(left - 6, y0 + row_h / 2 + 4, group, size=11, anchor="end"))
        counts = []
        for s, name in enumerate(series):
            vs = sorted(v for v in values.get((group, name), ()) if math.isfinite(v))
            counts.append(str(len(vs)))
            y = y0 + 12 + 16 * s
            colour = PALETTE[s % len(PALETTE)]
            for v in vs:
                parts.append(
                    f'<circle cx="{px(v):.1f}" cy="{y:.1f}" r="2.5" fill="{colour}" fill-opacity="0.55">'
                    f"<title>{escape(group)}, {escape(name)}: {v:.4g} {escape(unit)}</title></circle>"
                )
            if vs:
                median = vs[len(vs) // 2] if len(vs) % 2 else (vs[len(vs) // 2 - 1] + vs[len(vs) // 2]) / 2
                parts.append(
                    f'<line x1="{px(median):.1f}" x2="{px(median):.1f}" y1="{y - 6:.1f}" y2="{y + 6:.1f}" '
                    f'stroke="#000" stroke-width="2"><title>median {median:.4g} {escape(unit)}</title></line>'
                )
        parts.append(
            _t(left + pw + 6, y0 + row_h / 2 + 4, "n " + "/".join(counts), size=10, anchor="start", fill="#555")
        )
    parts.append("</svg>")
    return "".join(parts)
