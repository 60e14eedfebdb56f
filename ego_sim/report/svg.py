"""Small inline SVG charts drawn in Python: a heatmap, grouped bars, a metric against density.

Every text that reaches the SVG goes through :func:`html.escape`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from html import escape

_FONT = 'font-family="system-ui, sans-serif"'


def _t(
    x: float, y: float, text: str, *, size: int = 12, anchor: str = "middle", weight: str = "normal", fill: str = "#222"
) -> str:
    return (
        f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" '
        f'font-weight="{weight}" fill="{fill}">{escape(text)}</text>'
    )


def heatmap(counts: Sequence[Sequence[int]], rows: Sequence[str], cols: Sequence[str], title: str) -> str:
    """Counts with rows = ideal action, columns = chosen action; diagonal shaded blue, errors red."""
    cw, ch, left, top = 92, 36, 112, 48
    width, height = left + cw * len(cols) + 8, top + ch * len(rows) + 30
    parts = [
        f'<svg class="chart heatmap" role="img" viewBox="0 0 {width} {height}" width="{width}" '
        f'height="{height}" {_FONT} xmlns="http://www.w3.org/2000/svg">',
        f"<title>{escape(title)}</title>",
        _t(width / 2, 16, title, size=13, weight="bold"),
    ]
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


_PALETTE = ("#2166ac", "#d6604d", "#4d9221", "#8073ac", "#e08214", "#35978f")


def grouped_bars(
    groups: Sequence[str],
    series: Sequence[str],
    values: dict[tuple[str, str], float],
    title: str,
    *,
    reference: dict[str, float] | None = None,
) -> str:
    """Bars of ``values[(group, series)]``; ``reference[group]`` draws a dashed mark (the paper's figure)."""
    bw, gap, left, top, plot_h = 26, 28, 44, 34, 150
    n = max(1, len(series))
    width = left + len(groups) * (n * bw + gap) + 150
    height = top + plot_h + 40
    vmax = max([*values.values(), *(reference or {}).values(), 1.0])
    scale = plot_h / _nice(vmax)
    parts = [
        f'<svg class="chart bars" role="img" viewBox="0 0 {width} {height}" width="{width}" '
        f'height="{height}" {_FONT} xmlns="http://www.w3.org/2000/svg">',
        f"<title>{escape(title)}</title>",
        _t(width / 2, 16, title, size=13, weight="bold"),
    ]
    for tick in _ticks(0, _nice(vmax)):
        y = top + plot_h - tick * scale
        parts.append(f'<line x1="{left}" x2="{width - 150}" y1="{y:.1f}" y2="{y:.1f}" stroke="#eee"/>')
        parts.append(_t(left - 4, y + 4, f"{tick:g}", size=10, anchor="end"))
    for g, group in enumerate(groups):
        x0 = left + g * (n * bw + gap) + gap / 2
        for s, name in enumerate(series):
            v = values.get((group, name), 0.0)
            h = v * scale
            parts.append(
                f'<rect x="{x0 + s * bw:.1f}" y="{top + plot_h - h:.1f}" width="{bw - 3}" height="{h:.1f}" '
                f'fill="{_PALETTE[s % len(_PALETTE)]}"><title>{escape(group)}, {escape(name)}: {v:g}'
                f"</title></rect>"
            )
            parts.append(_t(x0 + s * bw + bw / 2 - 1, top + plot_h - h - 3, f"{v:g}", size=10))
        if reference and group in reference:
            y = top + plot_h - reference[group] * scale
            parts.append(
                f'<line x1="{x0 - 4:.1f}" x2="{x0 + n * bw + 1:.1f}" y1="{y:.1f}" y2="{y:.1f}" '
                f'stroke="#000" stroke-dasharray="4 3"><title>paper: {reference[group]:g}</title></line>'
            )
        parts.append(_t(x0 + n * bw / 2, top + plot_h + 16, group, size=11))
    lx = width - 140
    for s, name in enumerate(series):
        parts.append(f'<rect x="{lx}" y="{top + s * 18}" width="12" height="12" fill="{_PALETTE[s % len(_PALETTE)]}"/>')
        parts.append(_t(lx + 18, top + s * 18 + 10, name, size=11, anchor="start"))
    if reference:
        y = top + len(series) * 18 + 6
        parts.append(f'<line x1="{lx}" x2="{lx + 12}" y1="{y}" y2="{y}" stroke="#000" stroke-dasharray="4 3"/>')
        parts.append(_t(lx + 18, y + 4, "paper (total)", size=11, anchor="start"))
    parts.append("</svg>")
    return "".join(parts)


def spread_plot(points: Sequence[tuple[float, float]], title: str, unit: str, *, series: str = "") -> str:
    """Values against density: one dot per seed, the mean as a line, min..max shaded."""
    width, height, left, right, top, bottom = 340, 210, 52, 12, 30, 36
    pw, ph = width - left - right, height - top - bottom
    parts = [
        f'<svg class="chart spread" role="img" viewBox="0 0 {width} {height}" width="{width}" '
        f'height="{height}" {_FONT} xmlns="http://www.w3.org/2000/svg">',
        f"<title>{escape(title)}</title>",
        _t(width / 2, 15, title, size=12, weight="bold"),
    ]
    if not points:
        parts.append(_t(width / 2, height / 2, "no data", size=12, fill="#888"))
        parts.append("</svg>")
        return "".join(parts)
    xs = sorted({p[0] for p in points})
    ys = [p[1] for p in points]
    x_lo, x_hi = (xs[0] - 1, xs[0] + 1) if len(xs) == 1 else (0.0, xs[-1] * 1.05)
    y_lo = min(0.0, min(ys))
    y_hi = _nice(max(ys)) if max(ys) > y_lo else y_lo + 1.0

    def px(x: float) -> float:
        return left + (x - x_lo) / (x_hi - x_lo) * pw

    def py(y: float) -> float:
        return top + ph - (y - y_lo) / (y_hi - y_lo) * ph

    for tick in _ticks(y_lo, y_hi):
        parts.append(f'<line x1="{left}" x2="{width - right}" y1="{py(tick):.1f}" y2="{py(tick):.1f}" stroke="#eee"/>')
        parts.append(_t(left - 4, py(tick) + 4, f"{tick:g}", size=10, anchor="end"))
    for x in xs:
        parts.append(_t(px(x), top + ph + 14, f"{x:g}", size=10))
    parts.append(_t(left + pw / 2, height - 4, "density [veh/km/lane]", size=10, fill="#555"))
    parts.append(
        _t(12, top + ph / 2, unit, size=10, fill="#555", anchor="middle").replace(
            "<text ", f'<text transform="rotate(-90 12 {top + ph / 2:.1f})" ', 1
        )
    )
    groups = {x: [p[1] for p in points if p[0] == x] for x in xs}
    upper = " ".join(f"{px(x):.1f},{py(max(v)):.1f}" for x, v in groups.items())
    lower = " ".join(f"{px(x):.1f},{py(min(v)):.1f}" for x, v in reversed(list(groups.items())))
    parts.append(f'<polygon points="{upper} {lower}" fill="rgba(33,102,172,0.15)" stroke="none"/>')
    mean = " ".join(f"{px(x):.1f},{py(sum(v) / len(v)):.1f}" for x, v in groups.items())
    parts.append(f'<polyline points="{mean}" fill="none" stroke="#2166ac" stroke-width="2"/>')
    for x, y in points:
        parts.append(
            f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="3" fill="#2166ac" fill-opacity="0.6">'
            f"<title>{escape(series)} {x:g} veh/km/lane: {y:.4g} {escape(unit)}</title></circle>"
        )
    parts.append("</svg>")
    return "".join(parts)


def _nice(v: float) -> float:
    """A round upper bound >= v."""
    if v <= 0:
        return 1.0
    mag = 10 ** math.floor(math.log10(v))
    for step in (1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10):
        if step * mag >= v:
            return step * mag
    return 10 * mag


def _ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    step = (hi - lo) / n
    return [round(lo + i * step, 10) for i in range(n + 1)]
