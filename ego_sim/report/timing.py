"""Where the time went: each episode's wall time by stage (the ``timings_s`` column), the median
episode, the outliers, and the report's section of them. Wall-clock figures differ from run to run.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from ego_sim.report import svg
from ego_sim.report.cells import esc
from ego_sim.report.tables import Row, as_float, columns_frame, numbers

OUTLIER_FACTOR = 5.0
"""An episode whose wall time exceeds this many times the median episode's is listed as an outlier."""


UNTIMED = "untimed"
"""The :func:`timings` column for wall time outside every timed stage (set-up, SUMO's start, ...)."""


def timings(rows: Sequence[Row]) -> pd.DataFrame:
    """One row per episode: ``episode_id``, ``wall_time_s``, ``sim_time_s``, one column per stage of
    the ``timings_s`` column (``"stage=seconds;..."``; dotted names are parts of a stage) and
    :data:`UNTIMED`, the rest of the wall time [s]."""
    df = columns_frame(rows, ["episode_id", "wall_time_s", "sim_time_s", "timings_s"])
    stages = pd.DataFrame(
        [
            {name: as_float(value) for name, _, value in (item.partition("=") for item in text.split(";") if item)}
            for text in df["timings_s"]
        ],
        index=df.index,
    ).astype(float)
    wall = numbers(df["wall_time_s"])
    top = [c for c in stages.columns if "." not in c]
    return pd.concat(
        [
            pd.DataFrame(
                {"episode_id": df["episode_id"], "wall_time_s": wall, "sim_time_s": numbers(df["sim_time_s"])}
            ),
            stages,
            pd.DataFrame({UNTIMED: (wall - stages[top].sum(axis=1)).clip(lower=0.0)} if top else {}, index=df.index),
        ],
        axis=1,
    )


def stage_columns(table: pd.DataFrame) -> list[str]:
    """The stage columns of a :func:`timings` table (parts included)."""
    return [c for c in table.columns if c not in ("episode_id", "wall_time_s", "sim_time_s")]


def median_wall_s(table: pd.DataFrame) -> float:
    """The median episode's wall time [s] in a :func:`timings` table (episodes that never ran,
    with no wall time, left out); NaN without any."""
    wall = table["wall_time_s"]
    return float(wall[wall > 0].median())


def outliers(table: pd.DataFrame, factor: float = OUTLIER_FACTOR) -> pd.DataFrame:
    """The episodes of a :func:`timings` table slower than ``factor`` times the median, slowest first,
    with ``times_median`` and the stage that took longest (``slowest_stage``, ``slowest_s`` [s])."""
    median = median_wall_s(table)
    slow = table[table["wall_time_s"] > factor * median] if median > 0 else table.iloc[0:0]
    slow = slow.sort_values("wall_time_s", ascending=False)
    stages = [c for c in stage_columns(table) if "." not in c]
    if not stages or slow.empty:
        return slow.assign(times_median=pd.Series(dtype=float), slowest_stage="", slowest_s=pd.Series(dtype=float))
    slowest = slow[stages].idxmax(axis=1)
    return slow.assign(
        times_median=slow["wall_time_s"] / median, slowest_stage=slowest, slowest_s=slow[stages].max(axis=1)
    )


def section(rows: Sequence[Row]) -> str:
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
            f"<li><b>{esc(r.episode_id)}</b>: {r.wall_time_s:.3g} s, {r.times_median:.0f}× the median"
            + (f"; most of it in {esc(r.slowest_stage)} ({r.slowest_s:.3g} s)" if r.slowest_stage else "")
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
