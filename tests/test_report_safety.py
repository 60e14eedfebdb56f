"""The fidelity and safety part of the report: decision agreement, its causes, SSM figures, worst episodes."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest
from test_report import paper_result, write_campaign

from ego_sim.campaign.csvfile import read_episodes_csv
from ego_sim.report import safety, svg
from ego_sim.report.build import build_report
from ego_sim.report.stats import wilson
from ego_sim.result import EpisodeResult


def scored(i: int, band: str, *, decisions: int, agreeing: int, **figures: object) -> EpisodeResult:
    r = paper_result(i, band, "keep_distance", "keep_distance")
    return dataclasses.replace(r, decisions=decisions, decisions_agreeing=agreeing, **figures)  # type: ignore[arg-type]


def campaign(tmp_path: Path) -> list[dict[str, str]]:
    results = [
        # slow: 100 decisions, 97 agreeing; the 3 disagreements had N wrong twice and W once.
        scored(0, "slow", decisions=60, agreeing=58, disagreements_N=2, free_N_fp=2, free_N_tn=58,
               min_ttc_s=1.2, min_ttc_footprint_s=1.25, max_drac_mps2=2.5, conflicts=1, max_decel_mps2=6.5,
               hard_brakes=1),
        scored(1, "slow", decisions=40, agreeing=39, disagreements_W=1, free_W_fn=1, min_ttc_footprint_s=4.0,
               max_decel_mps2=3.0),
        # fast: every decision agrees; one crash.
        dataclasses.replace(scored(2, "fast", decisions=30, agreeing=30, min_ttc_footprint_s=0.0, conflicts=2,
                                   min_ttc_s=0.0, max_decel_mps2=7.0, hard_brakes=2), crash="rear"),
        scored(3, "fast", decisions=30, agreeing=30, min_ttc_footprint_s=5.0, max_decel_mps2=1.0),
    ]  # fmt: skip
    write_campaign(tmp_path, results)
    return read_episodes_csv(tmp_path / "episodes.csv")


def test_agreement_per_band_and_scenario_with_wilson_intervals(tmp_path: Path) -> None:
    rows = campaign(tmp_path)
    table = {(a.band, a.scenario): a for a in safety.agreement_table(rows)}
    slow = table[("slow", safety.ALL)]
    assert (slow.agreement.k, slow.agreement.n) == (97, 100)
    assert slow.agreement.interval == pytest.approx(wilson(97, 100))
    assert table[("slow", "FFFF")].agreement.k == 97  # the one scenario of these rows
    assert table[("fast", safety.ALL)].agreement.rate == 1.0
    causes = {(c["band"], c["region"]): c for c in safety.disagreement_causes(rows)}
    assert (causes["slow", "N"]["with_region_wrong"], causes["slow", "N"]["disagreements"]) == (2, 3)
    assert causes["slow", "W"]["share"] == pytest.approx(1 / 3)
    assert (causes["slow", "N"]["false_free"], causes["slow", "W"]["false_occupied"]) == (2, 1)
    assert causes["fast", "N"]["share"] is None  # no disagreement to explain


def test_safety_figures_and_worst_episodes_first(tmp_path: Path) -> None:
    rows = campaign(tmp_path)
    table = {(s.band, s.scenario): s for s in safety.safety_table(rows)}
    slow = table[("slow", safety.ALL)]
    assert (slow.with_conflict.k, slow.with_conflict.n, slow.conflicts) == (1, 2, 1)
    assert (slow.min_ttc_s, slow.min_ttc_footprint_s, slow.max_drac_mps2) == (1.2, 1.25, 2.5)
    assert slow.median_min_ttc_footprint_s == pytest.approx((1.25 + 4.0) / 2)
    assert (slow.hard_braking.k, slow.max_decel_mps2) == (1, 6.5)
    assert table[("fast", safety.ALL)].crashed.k == 1
    worst = [r["episode_id"] for r in safety.worst_episodes(rows)]
    assert worst == ["FFFF-fast-r002", "FFFF-slow-r000", "FFFF-slow-r001", "FFFF-fast-r003"]


def test_the_report_writes_the_tables_and_plots_the_distributions(tmp_path: Path) -> None:
    campaign(tmp_path)
    built = build_report(tmp_path)
    names = {p.name for p in built.tables}
    assert {"agreement.csv", "disagreement_causes.csv", "safety.csv", "worst_episodes.csv"} <= names
    with (tmp_path / "worst_episodes.csv").open() as f:
        assert next(csv.DictReader(f))["crash"] == "rear"
    page = built.report.read_text()
    assert "Executes its policy: decision agreement" in page
    assert page.count('class="chart distribution"') == len(safety.SPREAD_FIGURES)
    assert "decision agreement 97.0%" in built.summary


def test_spread_plot_draws_a_dot_per_value_and_a_median() -> None:
    values = {("FFFF", "slow"): [1.0, 2.0, 4.0], ("FFFF", "fast"): [], ("TTTT", "slow"): [3.0]}
    out = svg.spread_plot(["FFFF", "TTTT"], values, ["slow", "fast"], "TTC", "s", threshold=3.0)
    assert out.count("<circle") == 4
    assert "median 2 s" in out
    assert "n 3/0" in out
    assert "no data" in svg.spread_plot(["FFFF"], {}, ["slow"], "TTC", "s")
