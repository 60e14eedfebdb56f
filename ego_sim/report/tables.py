"""Tables computed from ``episodes.csv`` rows: the paper's confusion matrices, correct rates and
crashes per band, and the density sweep's per-episode metrics. Pure functions over rows of strings.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

Row = dict[str, str]

# The paper's three behaviors, in the row/column order of its Tables 2 and 3.
ACTIONS: tuple[str, ...] = ("steady_motion", "keep_distance", "overtaking")
ACTION_TITLES: dict[str, str] = {
    "steady_motion": "Steady motion",
    "keep_distance": "Keep distance",
    "overtaking": "Overtaking",
}
OTHER = "(other)"
CRASH_TYPES: tuple[str, ...] = ("rear", "side", "other")

# The paper's results (Sect. 5): 160 runs per band, 10 per configuration.
PAPER_CONFUSION: dict[str, tuple[tuple[int, ...], ...]] = {
    "slow": ((80, 0, 0), (0, 57, 3), (0, 9, 11)),  # Table 2, speeds in [3.5, 5] m/s
    "fast": ((80, 0, 0), (0, 44, 16), (0, 3, 17)),  # Table 3, speeds in [5, 10] m/s
}
PAPER_CORRECT_RATE: dict[str, float] = {"slow": 0.925, "fast": 0.881}
PAPER_CRASHES: dict[str, int] = {"slow": 4, "fast": 7}


def action_key(text: str) -> str:
    """``"Keep distance"``, ``"keep_distance"``, ``"keep-distance"`` -> ``"keep_distance"``."""
    return "_".join(text.strip().lower().replace("-", " ").replace("_", " ").split())


def action_title(key: str) -> str:
    return ACTION_TITLES.get(key, key.replace("_", " ").capitalize() if key else "(none)")


def as_float(value: str | None) -> float | None:
    if value is None or value.strip() == "":
        return None
    try:
        number = float(value)
    except ValueError:
        return None
    return number if math.isfinite(number) else None


def as_bool(value: str | None) -> bool:
    return (value or "").strip().lower() in ("true", "1", "yes")


def read_csv(path: Path) -> list[Row]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in rows:
            writer.writerow(["" if v is None else v for v in row])
    return path


def bands_in(rows: Iterable[Row]) -> list[str]:
    """Bands in the order slow, fast, then any other in order of appearance."""
    seen: list[str] = []
    for r in rows:
        b = r.get("band", "")
        if b not in seen:
            seen.append(b)
    known = [b for b in ("slow", "fast") if b in seen]
    return known + [b for b in seen if b not in known]


def ok_rows(rows: Iterable[Row], kind: str | None = None) -> list[Row]:
    return [r for r in rows if r.get("status") == "ok" and (kind is None or r.get("kind") == kind)]


# ----------------------------------------------------------------------------- paper campaign


@dataclass(frozen=True, slots=True)
class Confusion:
    """Counts of episodes by ideal action (rows) and chosen action (columns) in one band."""

    band: str
    rows: tuple[str, ...]
    cols: tuple[str, ...]
    counts: tuple[tuple[int, ...], ...]

    @property
    def total(self) -> int:
        return sum(map(sum, self.counts))

    @property
    def correct(self) -> int:
        return sum(self.counts[i][self.cols.index(a)] for i, a in enumerate(self.rows) if a in self.cols)


def confusion(rows: Iterable[Row], band: str) -> Confusion:
    """The confusion matrix of the successful paper episodes of ``band``, in the paper's layout.

    A chosen action outside the three behaviors (or none) goes to an extra ``(other)``
    column, present only when it is needed.
    """
    picked = [r for r in ok_rows(rows, "paper") if r.get("band") == band]
    cols = list(ACTIONS)
    if any(action_key(r.get("chosen_action", "")) not in ACTIONS for r in picked):
        cols.append(OTHER)
    counts = [[0] * len(cols) for _ in ACTIONS]
    for r in picked:
        ideal = action_key(r.get("ideal_action", ""))
        if ideal not in ACTIONS:
            continue
        chosen = action_key(r.get("chosen_action", ""))
        counts[ACTIONS.index(ideal)][cols.index(chosen if chosen in ACTIONS else OTHER)] += 1
    return Confusion(band=band, rows=ACTIONS, cols=tuple(cols), counts=tuple(tuple(c) for c in counts))


@dataclass(frozen=True, slots=True)
class BandSummary:
    """Correct rate and crashes of one band, beside the paper's figures."""

    band: str
    episodes: int
    ok: int
    failed: int
    correct: int
    crashes: dict[str, int]
    paper_correct_rate: float | None
    paper_crashes: int | None

    @property
    def correct_rate(self) -> float | None:
        return self.correct / self.ok if self.ok else None

    @property
    def crash_total(self) -> int:
        return sum(self.crashes.values())


def crash_types_in(rows: Iterable[Row]) -> list[str]:
    seen = [c for c in CRASH_TYPES]
    for r in rows:
        c = r.get("crash", "")
        if c and c not in seen:
            seen.append(c)
    return seen


def band_summaries(rows: Sequence[Row], kind: str = "paper") -> list[BandSummary]:
    mine = [r for r in rows if r.get("kind") == kind]
    types = crash_types_in(mine)
    out = []
    for band in bands_in(mine):
        in_band = [r for r in mine if r.get("band") == band]
        good = ok_rows(in_band)
        crashes = {t: sum(1 for r in good if r.get("crash") == t) for t in types}
        out.append(
            BandSummary(
                band=band,
                episodes=len(in_band),
                ok=len(good),
                failed=len(in_band) - len(good),
                correct=sum(1 for r in good if as_bool(r.get("correct"))),
                crashes=crashes,
                paper_correct_rate=PAPER_CORRECT_RATE.get(band) if kind == "paper" else None,
                paper_crashes=PAPER_CRASHES.get(band) if kind == "paper" else None,
            )
        )
    return out


def write_paper_tables(out_dir: Path, rows: Sequence[Row]) -> list[Path]:
    """``confusion_<band>.csv``, ``bands.csv`` and ``crashes.csv``."""
    written = []
    for band in bands_in(r for r in rows if r.get("kind") == "paper"):
        m = confusion(rows, band)
        written.append(
            write_csv(
                out_dir / f"confusion_{band}.csv",
                ["ideal \\ chosen", *(action_title(c) if c != OTHER else OTHER for c in m.cols)],
                [[action_title(a), *counts] for a, counts in zip(m.rows, m.counts, strict=True)],
            )
        )
    summaries = band_summaries(rows)
    types = crash_types_in(r for r in rows if r.get("kind") == "paper")
    written.append(
        write_csv(
            out_dir / "bands.csv",
            [
                "band",
                "episodes",
                "ok",
                "failed",
                "correct",
                "correct_rate",
                "paper_correct_rate",
                "crashes",
                *(f"crashes_{t}" for t in types),
                "paper_crashes",
            ],
            [
                [
                    s.band,
                    s.episodes,
                    s.ok,
                    s.failed,
                    s.correct,
                    _round(s.correct_rate),
                    s.paper_correct_rate,
                    s.crash_total,
                    *(s.crashes[t] for t in types),
                    s.paper_crashes,
                ]
                for s in summaries
            ],
        )
    )
    written.append(
        write_csv(
            out_dir / "crashes.csv",
            ["band", "crash_type", "count"],
            [[s.band, t, s.crashes[t]] for s in summaries for t in types],
        )
    )
    return written


def _round(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(x, digits)


def paper_summary_text(rows: Sequence[Row]) -> str:
    """The end-of-run comparison with the paper: correct rate, crashes, confusion matrices."""
    summaries = band_summaries(rows)
    if not summaries:
        return ""
    lines = ["Correct behavior and crashes per band (ours vs. the paper's 160 runs per band):"]
    lines.append(f"  {'band':<6}{'episodes':>9}{'failed':>8}{'correct':>16}{'paper':>8}   {'crashes':<24}{'paper':>6}")
    for s in summaries:
        rate = f"{s.correct} ({100 * s.correct_rate:.1f}%)" if s.correct_rate is not None else "-"
        paper = f"{100 * s.paper_correct_rate:.1f}%" if s.paper_correct_rate is not None else "-"
        kinds = ", ".join(f"{t} {n}" for t, n in s.crashes.items() if n) or "none"
        crashes = f"{s.crash_total} ({kinds})"
        paper_c = str(s.paper_crashes) if s.paper_crashes is not None else "-"
        lines.append(f"  {s.band:<6}{s.episodes:>9}{s.failed:>8}{rate:>16}{paper:>8}   {crashes:<24}{paper_c:>6}")
    for s in summaries:
        m = confusion(rows, s.band)
        theirs_m = PAPER_CONFUSION.get(s.band)
        table = {"slow": "Table 2", "fast": "Table 3"}.get(s.band, "")
        head = [action_title(c)[:13] if c != OTHER else OTHER for c in m.cols]
        lines.append("")
        left = f"  Confusion, {s.band} band (rows: ideal, columns: chosen)"
        lines.append(f"{left:<70}" + (f"paper's {table}" if theirs_m else ""))
        lines.append(
            f"  {'':<15}"
            + "".join(f"{h:>14}" for h in head).ljust(53)
            + ("".join(f"{action_title(c)[:13]:>14}" for c in ACTIONS) if paper else "")
        )
        for i, a in enumerate(m.rows):
            ours = "".join(f"{n:>14}" for n in m.counts[i]).ljust(len(m.cols) * 14)
            theirs = "".join(f"{n:>14}" for n in theirs_m[i]) if theirs_m else ""
            lines.append(f"  {action_title(a):<15}{ours:<53}{theirs}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- density sweep


@dataclass(frozen=True, slots=True)
class DensityMetric:
    """A per-episode figure of a density sweep.

    Attributes:
        name: column name in ``density_summary.csv``.
        title: axis title in the report.
        unit: unit of the values.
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
    return (1.0 if row.get("crash") else 0.0) / km * 100.0 if km > 0 else None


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


def density_rows(rows: Sequence[Row]) -> list[dict[str, object]]:
    """One record per density episode (density x band x seed), sorted by density, band, repetition."""
    out: list[dict[str, object]] = []
    mine = [r for r in rows if r.get("kind") == "density"]
    order = {b: i for i, b in enumerate(bands_in(mine))}
    mine.sort(
        key=lambda r: (
            as_float(r.get("density_veh_per_km_per_lane")) or 0.0,
            order[r.get("band", "")],
            int(as_float(r.get("repetition")) or 0),
        )
    )
    for r in mine:
        ok = r.get("status") == "ok"
        rec: dict[str, object] = {
            "density_veh_per_km_per_lane": as_float(r.get("density_veh_per_km_per_lane")),
            "band": r.get("band", ""),
            "repetition": r.get("repetition", ""),
            "seed": r.get("seed", ""),
            "episode_id": r.get("episode_id", ""),
            "status": r.get("status", ""),
            "end_reason": r.get("end_reason", ""),
            "distance_km": _round((as_float(r.get("distance_m")) or 0.0) / 1000.0, 5),
            "crash": r.get("crash", ""),
        }
        for m in DENSITY_METRICS.values():
            rec[m.name] = _round(m.value(r), 5) if ok else None
        out.append(rec)
    return out


def write_density_table(out_dir: Path, rows: Sequence[Row]) -> Path:
    records = density_rows(rows)
    header = [*DENSITY_ID_COLUMNS, *DENSITY_METRICS]
    return write_csv(out_dir / "density_summary.csv", header, [[rec.get(h) for h in header] for rec in records])


def density_pooled(rows: Sequence[Row]) -> list[dict[str, object]]:
    """Per density and band, pooled over seeds: crashes per 100 km of all km driven, mean speed,
    overtakes, the smallest time-to-collision, SUMO's collisions."""
    records = [r for r in density_rows(rows) if r["status"] == "ok"]
    keys = sorted({(float(str(r["density_veh_per_km_per_lane"])), str(r["band"])) for r in records})
    out: list[dict[str, object]] = []
    for density, band in keys:
        group = [r for r in records if r["density_veh_per_km_per_lane"] == density and r["band"] == band]

        def values(name: str, group: list[dict[str, object]] = group) -> list[float]:
            return [float(str(r[name])) for r in group if r[name] is not None]

        km = sum(values("distance_km"))
        crashes = sum(1 for r in group if r["crash"])
        speeds, ttc, road = values("mean_speed_mps"), values("min_ttc_s"), values("time_to_drive_road_s")
        out.append(
            {
                "density_veh_per_km_per_lane": density,
                "band": band,
                "runs": len(group),
                "km": round(km, 4),
                "crashes": crashes,
                "crashes_per_100km": round(100 * crashes / km, 4) if km > 0 else None,
                "mean_speed_mps": round(sum(speeds) / len(speeds), 4) if speeds else None,
                "overtakes_started": sum(values("overtakes_started")),
                "overtakes_completed": sum(values("overtakes_completed")),
                "overtakes_aborted": sum(values("overtakes_aborted")),
                "reached_end": len(road),
                "mean_time_to_drive_road_s": round(sum(road) / len(road), 3) if road else None,
                "min_ttc_s": min(ttc) if ttc else None,
                "sumo_collisions": sum(values("sumo_collisions")),
            }
        )
    return out


def density_summary_text(rows: Sequence[Row]) -> str:
    """The pooled density table as text, printed at the end of a density campaign."""
    pooled = density_pooled(rows)
    if not pooled:
        return ""

    def show(x: object, fmt: str) -> str:
        return "-" if x is None else format(x, fmt)

    lines = [
        "Density sweep (pooled over seeds):",
        f"  {'veh/km/lane':>11}{'band':>6}{'runs':>6}{'km':>8}{'crash/100km':>13}{'speed m/s':>11}"
        f"{'overtakes':>11}{'road s':>9}{'min TTC s':>11}{'SUMO coll.':>11}",
    ]
    for p in pooled:
        lines.append(
            f"  {p['density_veh_per_km_per_lane']:>11g}{p['band']:>6}{p['runs']:>6}{p['km']:>8.2f}"
            f"{show(p['crashes_per_100km'], '.2f'):>13}{show(p['mean_speed_mps'], '.2f'):>11}"
            f"{p['overtakes_started']:>11g}{show(p['mean_time_to_drive_road_s'], '.0f'):>9}"
            f"{show(p['min_ttc_s'], '.2f'):>11}{p['sumo_collisions']:>11g}"
        )
    return "\n".join(lines)
