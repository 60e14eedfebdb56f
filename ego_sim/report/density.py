"""The density sweep's figures from ``episodes.csv`` rows: one record per episode
(``density_summary.csv``) and, per density and band, the figures pooled over seeds with their
95 % intervals (:mod:`ego_sim.report.stats`), as a table and as the text a density campaign prints.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ego_sim.report.stats import poisson_score, wilson
from ego_sim.report.tables import MIN_KM_FOR_RATE, RATE_NOTE, Row, as_float, bands_in, records, rounded, write_csv


@dataclass(frozen=True, slots=True)
class DensityMetric:
    """A per-episode figure of a density sweep.

    Attributes:
        name: column name in ``density_summary.csv``.
        title: axis title in the report.
        unit: unit of the values (``"count"`` ones are written as integers).
        value: computes the figure from an ``episodes.csv`` row (None when undefined).
    """

    name: str
    title: str
    unit: str
    value: Callable[[Row], float | None]


DENSITY_METRICS: dict[str, DensityMetric] = {}


def density_metric(name: str, title: str, unit: str) -> Callable[[Callable[[Row], float | None]], DensityMetric]:
    """Register a density metric under ``name``; a name can be registered once."""

    def register(fn: Callable[[Row], float | None]) -> DensityMetric:
        if name in DENSITY_METRICS:
            raise ValueError(f"density metric {name!r} is already registered")
        metric = DensityMetric(name=name, title=title, unit=unit, value=fn)
        DENSITY_METRICS[name] = metric
        return metric

    return register


def _share(row: Row, key: str) -> float | None:
    total = as_float(row.get("sim_time_s"))
    part = as_float(row.get(key))
    return part / total if total and part is not None else None


@density_metric("crashes_per_100km", "Ego crashes per 100 km driven", "1/100 km")
def _crashes_per_100km(row: Row) -> float | None:
    km = (as_float(row.get("distance_m")) or 0.0) / 1000.0
    return (1.0 if row.get("crash") else 0.0) / km * 100.0 if km >= MIN_KM_FOR_RATE else None


@density_metric("steady_motion_share", "Time share: steady motion", "fraction")
def _steady(row: Row) -> float | None:
    return _share(row, "steady_motion_time_s")


@density_metric("keep_distance_share", "Time share: keep distance", "fraction")
def _keep(row: Row) -> float | None:
    return _share(row, "keep_distance_time_s")


@density_metric("overtaking_share", "Time share: overtaking", "fraction")
def _overtaking(row: Row) -> float | None:
    return _share(row, "overtaking_time_s")


@density_metric("overtakes_started", "Overtakes started", "count")
def _started(row: Row) -> float | None:
    return as_float(row.get("overtakes_started"))


@density_metric("overtakes_completed", "Overtakes completed", "count")
def _completed(row: Row) -> float | None:
    return as_float(row.get("overtakes_completed"))


@density_metric("overtakes_aborted", "Overtakes aborted", "count")
def _aborted(row: Row) -> float | None:
    return as_float(row.get("overtakes_aborted"))


@density_metric("mean_speed_mps", "Mean ego speed", "m/s")
def _speed(row: Row) -> float | None:
    return as_float(row.get("mean_speed_mps"))


@density_metric("time_to_drive_road_s", "Time to drive the whole road", "s")
def _road_time(row: Row) -> float | None:
    return as_float(row.get("sim_time_s")) if row.get("end_reason") == "end_of_road" else None


@density_metric("min_ttc_s", "Minimum time-to-collision", "s")
def _ttc(row: Row) -> float | None:
    return as_float(row.get("min_ttc_s"))


@density_metric("sumo_collisions", "SUMO collisions among other cars", "count")
def _sumo(row: Row) -> float | None:
    return as_float(row.get("sumo_collisions"))


DENSITY_ID_COLUMNS: tuple[str, ...] = (
    "density_veh_per_km_per_lane",
    "band",
    "repetition",
    "seed",
    "episode_id",
    "status",
    "end_reason",
    "distance_km",
    "crash",
)


def _metric_value(metric: DensityMetric, row: Row) -> float | int | None:
    value = metric.value(row)
    if value is not None and not math.isfinite(value):  # a ratio over a vanishing distance or time
        return None
    if value is not None and metric.unit == "count" and value.is_integer():
        return int(value)
    return rounded(value, 5)


def density_rows(rows: Sequence[Row]) -> list[dict[str, object]]:
    """One record per density episode (density x band x seed), sorted by density, band, repetition."""
    mine = [r for r in rows if r.get("kind") == "density"]
    order = {b: i for i, b in enumerate(bands_in(mine))}
    mine.sort(
        key=lambda r: (
            as_float(r.get("density_veh_per_km_per_lane")) or 0.0,
            order[r.get("band", "")],
            int(as_float(r.get("repetition")) or 0),
        )
    )
    out: list[dict[str, object]] = []
    for r in mine:
        rec: dict[str, object] = {c: r.get(c, "") for c in DENSITY_ID_COLUMNS}
        rec["density_veh_per_km_per_lane"] = as_float(r.get("density_veh_per_km_per_lane"))
        rec["distance_km"] = rounded((as_float(r.get("distance_m")) or 0.0) / 1000.0, 5)
        ok = r.get("status") == "ok"
        rec.update({m.name: _metric_value(m, r) if ok else None for m in DENSITY_METRICS.values()})
        out.append(rec)
    return out


def write_density_table(out_dir: Path, rows: Sequence[Row]) -> Path:
    records_ = density_rows(rows)
    header = [*DENSITY_ID_COLUMNS, *DENSITY_METRICS]
    return write_csv(out_dir / "density_summary.csv", header, [[rec.get(h) for h in header] for rec in records_])


POOLED_COLUMNS: tuple[str, ...] = (
    "density_veh_per_km_per_lane",
    "band",
    "runs",
    "km",
    "crashes",
    "crash_rate",
    "crash_rate_low",
    "crash_rate_high",
    "crashes_per_100km",
    "crashes_per_100km_low",
    "crashes_per_100km_high",
    "mean_speed_mps",
    "overtakes_started",
    "overtakes_completed",
    "overtakes_aborted",
    "reached_end",
    "mean_time_to_drive_road_s",
    "min_ttc_s",
    "sumo_collisions",
)
"""The columns of :func:`density_pooled`'s records, in order."""


POOLED_COUNTS: tuple[str, ...] = (
    "runs",
    "crashes",
    "overtakes_started",
    "overtakes_completed",
    "overtakes_aborted",
    "reached_end",
    "sumo_collisions",
)


def density_pooled(rows: Sequence[Row]) -> list[dict[str, object]]:
    """Per density and band, pooled over seeds: crashes per 100 km of all km driven (with the
    score interval), the share of runs that crashed (with Wilson's), mean speed, overtakes,
    the smallest time-to-collision, SUMO's collisions."""
    ok = [r for r in density_rows(rows) if r["status"] == "ok"]
    if not ok:
        return []
    df = pd.DataFrame(ok)
    figures = [*DENSITY_METRICS, "distance_km"]
    df[figures] = df[figures].apply(pd.to_numeric)
    pooled = (
        df.assign(crashed=df["crash"] != "")
        .groupby(["density_veh_per_km_per_lane", "band"], sort=False)
        .agg(
            runs=("episode_id", "size"),
            km=("distance_km", "sum"),
            crashes=("crashed", "sum"),
            mean_speed_mps=("mean_speed_mps", "mean"),
            overtakes_started=("overtakes_started", "sum"),
            overtakes_completed=("overtakes_completed", "sum"),
            overtakes_aborted=("overtakes_aborted", "sum"),
            reached_end=("time_to_drive_road_s", "count"),
            mean_time_to_drive_road_s=("time_to_drive_road_s", "mean"),
            min_ttc_s=("min_ttc_s", "min"),
            sumo_collisions=("sumo_collisions", "sum"),
        )
        .reset_index()
    )  # density_rows come sorted by density, then band (slow, fast, others)
    pooled[list(POOLED_COUNTS)] = pooled[list(POOLED_COUNTS)].astype(int)
    crashes, runs, km = pooled["crashes"], pooled["runs"], pooled["km"]
    shares = [wilson(int(k), int(n)) for k, n in zip(crashes, runs, strict=True)]
    per_km = [
        poisson_score(int(k), d / 100.0) if d >= MIN_KM_FOR_RATE else (math.nan, math.nan)
        for k, d in zip(crashes, km, strict=True)
    ]
    pooled = pooled.assign(
        km=km.round(4),
        crash_rate=(crashes / runs).round(4),
        crash_rate_low=[round(lo, 4) for lo, _ in shares],
        crash_rate_high=[round(hi, 4) for _, hi in shares],
        crashes_per_100km=(100 * crashes / km).where(km >= MIN_KM_FOR_RATE).round(4),
        crashes_per_100km_low=[round(lo, 4) for lo, _ in per_km],
        crashes_per_100km_high=[round(hi, 4) for _, hi in per_km],
        mean_speed_mps=pooled["mean_speed_mps"].round(4),
        mean_time_to_drive_road_s=pooled["mean_time_to_drive_road_s"].round(3),
    )
    return records(pooled[list(POOLED_COLUMNS)])


def density_summary_text(rows: Sequence[Row]) -> str:
    """The pooled density table as text, printed at the end of a density campaign."""
    pooled = density_pooled(rows)
    if not pooled:
        return ""

    def show(x: object, fmt: str) -> str:
        return "–" if x is None else format(x, fmt)

    lines = [
        "Density sweep (pooled over seeds; [95% interval]):",
        f"  {'veh/km/lane':>11}{'band':>6}{'runs':>6}{'km':>8}  {'crashes/100 km':<22}{'speed m/s':>10}"
        f"{'overtakes':>11}{'road s':>9}{'min TTC s':>11}{'SUMO coll.':>11}",
    ]
    for p in pooled:
        rate = show(p["crashes_per_100km"], ".2f")
        if p["crashes_per_100km_high"] is not None:
            rate += f" [{p['crashes_per_100km_low']:.2f}–{p['crashes_per_100km_high']:.2f}]"
        lines.append(
            f"  {p['density_veh_per_km_per_lane']:>11g}{p['band']:>6}{p['runs']:>6}{p['km']:>8.2f}  {rate:<22}"
            f"{show(p['mean_speed_mps'], '.2f'):>10}{p['overtakes_started']:>11}"
            f"{show(p['mean_time_to_drive_road_s'], '.0f'):>9}{show(p['min_ttc_s'], '.2f'):>11}"
            f"{p['sumo_collisions']:>11}"
        )
    if any(p["crashes_per_100km"] is None for p in pooled):
        lines.append(f"  {RATE_NOTE}")
    return "\n".join(lines)
