"""Tables computed from ``episodes.csv`` rows: the paper's confusion matrices, correct rates and
crashes per band and per scenario, and the helpers every table of the report shares (reading
the rows' strings, writing a table whole). The other tables: :mod:`ego_sim.report.density`,
:mod:`ego_sim.report.perception`, :mod:`ego_sim.report.timing`, :mod:`ego_sim.report.safety`,
:mod:`ego_sim.report.compare`, :mod:`ego_sim.report.sweep`.

Rows come in as dicts of strings (as the CSV holds them); the grouping is done with pandas.
Every rate carries its 95 % interval from :mod:`ego_sim.report.stats`.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import get_args

import pandas as pd

from ego_sim.campaign.csvfile import BAND_NAME, atomic_file
from ego_sim.report.stats import Share, poisson_score
from ego_sim.types import CrashKind

Row = dict[str, str]

# The paper's three behaviors, in the row/column order of its Tables 2 and 3.
ACTIONS: tuple[str, ...] = ("steady_motion", "keep_distance", "overtaking")
ACTION_TITLES: dict[str, str] = {
    "steady_motion": "Steady motion",
    "keep_distance": "Keep distance",
    "overtaking": "Overtaking",
}
OTHER = "(other)"
CRASH_TYPES: tuple[str, ...] = get_args(CrashKind)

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


def confusion_file(band: str) -> str:
    """The confusion table's file name for ``band``: a band name as campaign specs write it, never a path."""
    if not BAND_NAME.fullmatch(band):
        raise ValueError(f"no confusion table for band {band!r}")
    return f"confusion_{band}.csv"


# The report's tables besides confusion_<band>.csv and sweep_<field>.csv (it removes those a
# folder no longer has data for).
TABLE_FILES: tuple[str, ...] = (
    "bands.csv",
    "crashes.csv",
    "scenarios.csv",
    "density_summary.csv",
    "agreement.csv",
    "disagreement_causes.csv",
    "safety.csv",
    "worst_episodes.csv",
    "policies.csv",
    "policies_by_scenario.csv",
    "states.csv",
)


def is_table_file(name: str) -> bool:
    """True for the name of one of the report's tables: :data:`TABLE_FILES`, ``confusion_<band>.csv``
    for a band name, ``sweep_<field>.csv`` for an episode field."""
    from ego_sim.spec import spec_fields

    band = name.removeprefix("confusion_").removesuffix(".csv")
    field = name.removeprefix("sweep_").removesuffix(".csv")
    return (
        name in TABLE_FILES
        or (name == f"confusion_{band}.csv" and BAND_NAME.fullmatch(band) is not None)
        or (name == f"sweep_{field}.csv" and field in spec_fields())
    )


def _table_path(path: Path) -> Path:
    if not is_table_file(path.name):
        raise ValueError(f"{path.name!r} is not one of the report's tables")
    return path


def write_frame(path: Path, table: pd.DataFrame) -> Path:
    """Write a pandas table whole (a temporary file, then a rename)."""
    with atomic_file(_table_path(path)) as f:
        table.to_csv(f, index=False)
    return path


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> Path:
    """Write a table whole (a temporary file, then a rename)."""
    with atomic_file(_table_path(path)) as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in rows:
            writer.writerow(["" if _missing(v) else v for v in row])
    return path


def _missing(value: object) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def frame(rows: Iterable[Row], columns: Sequence[str] = ()) -> pd.DataFrame:
    """The rows as a DataFrame of strings, with every one of ``columns`` present ("" where missing)."""
    df = pd.DataFrame.from_records(list(rows))
    for c in columns:
        if c not in df.columns:
            df[c] = ""
    return df.fillna("").astype(str)


def columns_frame(rows: Iterable[Row], columns: Sequence[str]) -> pd.DataFrame:
    """:func:`frame` of just ``columns`` (an episode row has about a hundred: a tenth of the cost)."""
    return frame(({c: r.get(c, "") for c in columns} for r in rows), columns)


def numbers(column: pd.Series) -> pd.Series:
    """A column of strings as floats; blanks, text and infinities become NaN (as :func:`as_float`)."""
    values = pd.to_numeric(column, errors="coerce")
    return values.where(values.abs() != math.inf)


def records(df: pd.DataFrame) -> list[dict[str, object]]:
    """The rows of ``df`` as dicts of plain Python values, None where a value is missing."""
    return [{k: None if _missing(v) else _plain(v) for k, v in row.items()} for row in df.to_dict("records")]


def _plain(value: object) -> object:
    item = getattr(value, "item", None)  # numpy scalars -> int / float / bool
    return item() if callable(item) else value


def bands_in(rows: Iterable[Row]) -> list[str]:
    """Bands in the order slow, fast, then any other in order of appearance."""
    seen = list(dict.fromkeys(r.get("band", "") for r in rows))
    known = [b for b in ("slow", "fast") if b in seen]
    return known + [b for b in seen if b not in known]


def rounded(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(x, digits)


def config_order(code: str) -> tuple[str, ...]:
    """Sort key for configuration codes: the policy table's order (N varies fastest, F before T)."""
    return tuple(reversed(code))


# ----------------------------------------------------------------------------- paper campaign

_PAPER_COLUMNS = ("kind", "status", "band", "config", "ideal_action", "chosen_action", "correct", "crash", "distance_m")


def _paper_frame(rows: Iterable[Row]) -> pd.DataFrame:
    """The :data:`_PAPER_COLUMNS` of the rows (the report builds this frame nine times)."""
    return columns_frame(rows, _PAPER_COLUMNS)


MIN_KM_FOR_RATE = 1.0
"""A rate per distance (crashes per 100 km) needs at least this distance driven [km]; below it the
rate is left blank: one crash in a 21 m drive would read as 4766 crashes per 100 km."""

RATE_NOTE = f"crashes per 100 km: – where less than {MIN_KM_FOR_RATE:g} km was driven (too short to be a rate)"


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
    # Counted in Python: the report asks for it six times, and pandas' crosstab took 15 ms each time.
    picked = [
        (action_key(_text(r, "ideal_action")), action_key(_text(r, "chosen_action")))
        for r in rows
        if _text(r, "kind") == "paper" and _text(r, "status") == "ok" and _text(r, "band") == band
    ]
    cols = (*ACTIONS, *((OTHER,) if any(chosen not in ACTIONS for _, chosen in picked) else ()))
    cells = Counter((ideal, chosen if chosen in ACTIONS else OTHER) for ideal, chosen in picked if ideal in ACTIONS)
    counts = tuple(tuple(cells[ideal, chosen] for chosen in cols) for ideal in ACTIONS)
    return Confusion(band=band, rows=ACTIONS, cols=cols, counts=counts)


def _text(row: Row, column: str) -> str:
    """A row's value as :func:`frame` has it: a string, "" where missing."""
    value = row.get(column)
    return "" if _missing(value) else str(value)


@dataclass(frozen=True, slots=True)
class BandSummary:
    """Correct rate and crashes of one band, beside the paper's figures.

    ``crashes`` counts crashed episodes by the first crash's kind; ``km`` is the distance the
    successful episodes drove [km].
    """

    band: str
    episodes: int
    ok: int
    failed: int
    correct: int
    crashes: dict[str, int]
    paper_correct_rate: float | None
    paper_crashes: int | None
    km: float = 0.0

    @property
    def correct_rate(self) -> float | None:
        return self.correct / self.ok if self.ok else None

    @property
    def crash_total(self) -> int:
        return sum(self.crashes.values())

    @property
    def correct_share(self) -> Share:
        return Share(self.correct, self.ok)

    @property
    def crash_share(self) -> Share:
        """Crashed episodes among the successful ones."""
        return Share(self.crash_total, self.ok)

    @property
    def crashes_per_100km(self) -> tuple[float, float, float] | None:
        """(rate, low, high) [1/100 km], the interval from :func:`~ego_sim.report.stats.poisson_score`;
        None below :data:`MIN_KM_FOR_RATE` driven."""
        if self.km < MIN_KM_FOR_RATE:
            return None
        low, high = poisson_score(self.crash_total, self.km / 100.0)
        return 100.0 * self.crash_total / self.km, low, high


def crash_types_in(rows: Iterable[Row]) -> list[str]:
    crashes = [r.get("crash", "") for r in rows]
    return list(dict.fromkeys([*CRASH_TYPES, *(c for c in crashes if c)]))


def _outcomes(rows: Sequence[Row], kind: str) -> pd.DataFrame:
    """The ``kind`` episodes with boolean ``ok``, ``correct`` and ``crashed`` and the ``km`` they
    drove (0 for failed ones)."""
    df = _paper_frame(rows)
    mine = df[df["kind"] == kind]
    ok = mine["status"] == "ok"
    return mine.assign(
        ok=ok,
        correct=ok & mine["correct"].map(as_bool),
        crashed=ok & (mine["crash"] != ""),
        km=numbers(mine["distance_m"]).where(ok).fillna(0.0) / 1000.0,
    )


def band_summaries(rows: Sequence[Row], kind: str = "paper") -> list[BandSummary]:
    mine = _outcomes(rows, kind)
    types = crash_types_in(r for r in rows if r.get("kind") == kind)
    per_band = mine.groupby("band", sort=False).agg(
        episodes=("ok", "size"), ok=("ok", "sum"), correct=("correct", "sum"), km=("km", "sum")
    )
    good = mine[mine["ok"]]
    crashes = pd.crosstab(good["band"], good["crash"]).reindex(index=per_band.index, columns=types, fill_value=0)
    paper = kind == "paper"
    return [
        BandSummary(
            band=band,
            episodes=int(per_band.at[band, "episodes"]),
            ok=int(per_band.at[band, "ok"]),
            failed=int(per_band.at[band, "episodes"] - per_band.at[band, "ok"]),
            correct=int(per_band.at[band, "correct"]),
            crashes={t: int(crashes.at[band, t]) for t in types},
            paper_correct_rate=PAPER_CORRECT_RATE.get(band) if paper else None,
            paper_crashes=PAPER_CRASHES.get(band) if paper else None,
            km=float(per_band.at[band, "km"]),
        )
        for band in bands_in(r for r in rows if r.get("kind") == kind)
    ]


def scenario_table(rows: Sequence[Row], kind: str = "paper") -> pd.DataFrame:
    """Per scenario (configuration x band): episodes, failed, correct and crashed ones, with intervals.

    Rows in the policy table's configuration order, bands slow, fast, others.
    """
    table = (
        _outcomes(rows, kind)
        .groupby(["config", "band"], sort=False)
        .agg(
            ideal_action=("ideal_action", "max"),
            episodes=("ok", "size"),
            ok=("ok", "sum"),
            correct=("correct", "sum"),
            crashes=("crashed", "sum"),
        )
        .reset_index()
    )
    order = {b: i for i, b in enumerate(bands_in(r for r in rows if r.get("kind") == kind))}
    table = table.sort_values(
        ["config", "band"], key=lambda c: c.map(config_order if c.name == "config" else order.get)
    ).reset_index(drop=True)
    table["failed"] = table["episodes"] - table["ok"]
    for name in ("correct", "crashes"):
        shares = [_rate_and_interval(Share(int(k), int(n))) for k, n in zip(table[name], table["ok"], strict=True)]
        table[[f"{name}_rate", f"{name}_low", f"{name}_high"]] = pd.DataFrame(shares, index=table.index, dtype=float)
    return table


@dataclass(frozen=True, slots=True)
class PaperFigures:
    """A paper campaign's figures per band and per scenario, which the page, the tables and the printed
    summary each show: worked out once (pandas takes about 9 ms for them even on 32 episodes)."""

    bands: list[BandSummary]
    scenarios: pd.DataFrame


def paper_figures(rows: Sequence[Row]) -> PaperFigures:
    """:func:`band_summaries` and :func:`scenario_table` of the paper episodes among ``rows``."""
    return PaperFigures(band_summaries(rows), scenario_table(rows))


def write_paper_tables(out_dir: Path, rows: Sequence[Row], figures: PaperFigures | None = None) -> list[Path]:
    """``confusion_<band>.csv``, ``bands.csv``, ``crashes.csv`` and ``scenarios.csv`` (``figures``: the
    rows' :func:`paper_figures`, when the caller has them)."""
    figures = paper_figures(rows) if figures is None else figures
    written = []
    for band in bands_in(r for r in rows if r.get("kind") == "paper"):
        m = confusion(rows, band)
        written.append(
            write_csv(
                out_dir / confusion_file(band),
                ["ideal \\ chosen", *(action_title(c) if c != OTHER else OTHER for c in m.cols)],
                [[action_title(a), *counts] for a, counts in zip(m.rows, m.counts, strict=True)],
            )
        )
    summaries = figures.bands
    types = crash_types_in(r for r in rows if r.get("kind") == "paper")
    header = [
        "band",
        "episodes",
        "ok",
        "failed",
        "correct",
        "correct_rate",
        "correct_rate_low",
        "correct_rate_high",
        "paper_correct_rate",
        "crashes",
        *(f"crashes_{t}" for t in types),
        "crash_rate",
        "crash_rate_low",
        "crash_rate_high",
        "km",
        "crashes_per_100km",
        "crashes_per_100km_low",
        "crashes_per_100km_high",
        "paper_crashes",
    ]
    lines = []
    for s in summaries:
        per_km = s.crashes_per_100km or (None, None, None)
        lines.append(
            [
                s.band,
                s.episodes,
                s.ok,
                s.failed,
                s.correct,
                *_rate_and_interval(s.correct_share),
                s.paper_correct_rate,
                s.crash_total,
                *(s.crashes[t] for t in types),
                *_rate_and_interval(s.crash_share),
                round(s.km, 4),
                *(rounded(x) for x in per_km),
                s.paper_crashes,
            ]
        )
    written.append(write_csv(out_dir / "bands.csv", header, lines))
    written.append(
        write_csv(
            out_dir / "crashes.csv",
            ["band", "crash_type", "count"],
            [[s.band, t, s.crashes[t]] for s in summaries for t in types],
        )
    )
    written.append(write_frame(out_dir / "scenarios.csv", figures.scenarios))
    return written


def _rate_and_interval(share: Share) -> tuple[float | None, float | None, float | None]:
    low, high = share.interval or (None, None)
    return rounded(share.rate), rounded(low), rounded(high)


def paper_summary_text(rows: Sequence[Row], figures: PaperFigures | None = None) -> str:
    """The end-of-run comparison with the paper: correct rate, crashes, confusion matrices (``figures``:
    the rows' :func:`paper_figures`, when the caller has them).

    Every rate carries its Wilson 95 % interval in brackets.
    """
    summaries = band_summaries(rows) if figures is None else figures.bands
    if not summaries:
        return ""
    lines = [
        "Executes its policy (correct: the first decision is the policy's action for the scene) and crashes per "
        "band (ours vs. the paper's 160 runs per band; [95% Wilson interval]):",
        f"  {'band':<6}{'episodes':>9}{'failed':>8}  {'correct':<26}{'paper rate':>10}   {'crashes':<22}"
        f"{'crashed episodes':<19}{'paper crashes':>13}",
    ]
    for s in summaries:
        correct = f"{s.correct} ({s.correct_share.percent()})" if s.ok else "–"
        paper = f"{100 * s.paper_correct_rate:.1f}%" if s.paper_correct_rate is not None else "–"
        kinds = ", ".join(f"{t} {n}" for t, n in s.crashes.items() if n) or "none"
        crashes = f"{s.crash_total} ({kinds})"
        paper_c = str(s.paper_crashes) if s.paper_crashes is not None else "–"
        lines.append(
            f"  {s.band:<6}{s.episodes:>9}{s.failed:>8}  {correct:<26}{paper:>10}   {crashes:<22}"
            f"{s.crash_share.percent():<19}{paper_c:>13}"
        )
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
            + ("".join(f"{action_title(c)[:13]:>14}" for c in ACTIONS) if theirs_m else "")
        )
        for i, a in enumerate(m.rows):
            ours = "".join(f"{n:>14}" for n in m.counts[i]).ljust(len(m.cols) * 14)
            theirs = "".join(f"{n:>14}" for n in theirs_m[i]) if theirs_m else ""
            lines.append(f"  {action_title(a):<15}{ours:<53}{theirs}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- campaigns of a model's states


def write_state_table(out_dir: Path, rows: Sequence[Row]) -> Path:
    """``states.csv``: per lane, placed state and band, the episodes, the correct and the crashed ones."""
    mine = _outcomes(rows, "state")
    mine = mine.assign(lane=[r.get("lane", "") for r in rows if r.get("kind") == "state"])
    mine = mine.assign(placed_state=[r.get("placed_state", "") for r in rows if r.get("kind") == "state"])
    table = (
        mine.groupby(["lane", "placed_state", "band"], sort=False)
        .agg(ideal_action=("ideal_action", "max"), episodes=("ok", "size"), correct=("correct", "sum"),
             crashes=("crashed", "sum"))
        .reset_index()
    )  # fmt: skip
    header = ["lane", "state", "band", "ideal_action", "episodes", "correct", "crashes"]
    body = table[["lane", "placed_state", "band", "ideal_action", "episodes", "correct", "crashes"]].values.tolist()
    return write_csv(out_dir / "states.csv", header, body)


def state_summary_text(rows: Sequence[Row]) -> str:
    """Per band: episodes, correct (chosen = the policy's action in the placed state) and crashes."""
    summaries = band_summaries(rows, kind="state")
    if not summaries:
        return ""
    lines = ["Correct behavior and crashes per band (episodes placed from a state; [95% Wilson interval]):"]
    lines.append(f"  {'band':<6}{'episodes':>9}{'failed':>8}  {'correct':<26}{'crashes':<22}crashed episodes")
    for s in summaries:
        correct = f"{s.correct} ({s.correct_share.percent()})" if s.ok else "–"
        kinds = ", ".join(f"{t} {n}" for t, n in s.crashes.items() if n) or "none"
        lines.append(
            f"  {s.band:<6}{s.episodes:>9}{s.failed:>8}  {correct:<26}{f'{s.crash_total} ({kinds})':<22}"
            f"{s.crash_share.percent()}"
        )
    return "\n".join(lines)
