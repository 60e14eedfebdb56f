"""The report page's cells: every string from a spec, a CSV or a JSON file escaped (:func:`esc`),
shares with their interval in small print, numbers cut for a table (the CSV keeps them all).
"""

from __future__ import annotations

from html import escape

from ego_sim.report.stats import Share


def esc(value: object) -> str:
    return escape("" if value is None else str(value), quote=True)


CI = '<span class="nb">[95% CI]</span>'


def pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}%"


def share_cell(share: Share) -> str:
    """``92.5% [87.3–95.7]`` with the interval in small print; ``–`` without episodes."""
    text = share.percent()
    if "[" not in text:
        return text
    rate, _, rest = text.partition(" ")
    return f'{rate} <span class="ci">{rest}</span>'


def fig(x: float | None, fmt: str = ".2f") -> str:
    return "–" if x is None else format(x, fmt)


def short(value: str) -> str:
    """Floats with many digits cut to 4 significant decimals for the table (the CSV keeps them all)."""
    try:
        number = float(value)
    except ValueError:
        return value
    if "." in value and len(value) > 8:
        return f"{number:.4g}" if abs(number) < 1e-3 else f"{number:.4f}".rstrip("0").rstrip(".")
    return value
