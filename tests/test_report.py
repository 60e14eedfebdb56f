"""Reports from campaign files: the paper's tables, the density summary, and an escaped HTML page.

The rows are EpisodeResults written through the campaign's own store, so these tests
read exactly what a campaign writes (folders of earlier versions, an episodes.csv and
no store: tests/test_report_input.py).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import re
import sqlite3
import subprocess
from collections.abc import Sequence
from pathlib import Path

import pytest

from ego_sim import cli
from ego_sim.campaign.csvfile import read_episodes_csv
from ego_sim.campaign.fingerprint import fingerprint
from ego_sim.campaign.runner import policy_json
from ego_sim.campaign.store import VIDEOS_DIR, CampaignStore
from ego_sim.campaign.worker import Row, failed_row, result_row
from ego_sim.paths import DEFAULT_RULES
from ego_sim.provenance import provenance
from ego_sim.report.build import build_report
from ego_sim.report.density import DENSITY_METRICS, density_pooled, density_rows, density_summary_text
from ego_sim.report.html import render
from ego_sim.report.perception import perception_table
from ego_sim.report.stats import Share, poisson_score, wilson
from ego_sim.report.svg import log_ticks, nice_ticks, value_ticks
from ego_sim.report.tables import (
    PAPER_CONFUSION,
    band_summaries,
    confusion,
    confusion_file,
    paper_summary_text,
    scenario_table,
)
from ego_sim.report.timing import outliers, timings
from ego_sim.result import EpisodeResult
from ego_sim.spec import EpisodeSpec

IDEAL = {"TTTT": "steady_motion", "FFFF": "keep_distance", "FTTT": "overtaking"}


def paper_result(
    i: int, band: str, ideal: str, chosen: str, crash: str | None = None, name: str = "t"
) -> EpisodeResult:
    config = next(c for c, a in IDEAL.items() if a == ideal)
    return EpisodeResult(
        kind="paper",
        seed=1000 + i,
        config=config,
        band=band,
        density_veh_per_km_per_lane=None,
        perception="sensors",
        ideal_action=ideal,
        chosen_action=chosen,
        correct=ideal == chosen,
        crash=crash,
        crash_time_s=4.25 if crash else None,
        end_reason="crash" if crash else "duration",
        sim_time_s=20.0,
        wall_time_s=1.5,
        distance_m=120.0,
        timings_s={"sumo": 0.2},
        labels={"campaign": name, "episode_id": f"{config}-{band}-r{i:03d}", "repetition": str(i)},
    )


def papers_outcomes(band: str, name: str = "t") -> list[EpisodeResult]:
    """160 episodes whose ideal x chosen counts are the paper's Table 2 (slow) or 3 (fast)."""
    out: list[EpisodeResult] = []
    actions = ("steady_motion", "keep_distance", "overtaking")
    crashes = {"slow": ["rear", "rear", "side", "side"], "fast": ["rear"] * 4 + ["side"] * 3}[band]
    for i, ideal in enumerate(actions):
        for j, chosen in enumerate(actions):
            for _ in range(PAPER_CONFUSION[band][i][j]):
                crash = crashes.pop() if crashes and ideal != "steady_motion" else None
                out.append(paper_result(len(out), band, ideal, chosen, crash, name))
    return out


def write_campaign(out: Path, results: list[EpisodeResult], extra: Sequence[Row] = ()) -> None:
    """A campaign folder as the runner writes it: the store and its exports."""
    with CampaignStore.open(out, fingerprint({"test": out.name}, [], []), resume=False, overwrite=False) as store:
        store.start()
        for i, row in enumerate([*map(result_row, results), *extra]):
            store.add(i, row)


def write_records(out: Path, *, campaign: object = None, policy: object = None) -> None:
    """Store a ``campaign.json`` and/or ``policy.json`` record with ``out``'s episodes (as a resume does)."""
    with CampaignStore.open(out, fingerprint({"test": out.name}, [], []), resume=True, overwrite=False) as store:
        store.start(
            campaign=None if campaign is None else json.dumps(campaign),
            policy=None if policy is None else json.dumps(policy),
        )


def test_tables_reproduce_the_papers_figures_from_the_papers_outcomes(tmp_path: Path) -> None:
    failed = failed_row(
        EpisodeSpec(config="FTFT", band="slow", labels=(("campaign", "t"), ("episode_id", "FTFT-slow-x"))), "boom"
    )
    write_campaign(tmp_path, papers_outcomes("slow") + papers_outcomes("fast"), [failed])
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    assert len(rows) == 321
    for band in ("slow", "fast"):
        assert confusion(rows, band).counts == PAPER_CONFUSION[band]
    slow, fast = band_summaries(rows)
    assert (slow.band, slow.episodes, slow.ok, slow.failed, slow.correct) == ("slow", 161, 160, 1, 148)
    assert slow.correct_rate == pytest.approx(0.925)
    assert fast.correct_rate == pytest.approx(141 / 160)  # the paper rounds it to 88.1%
    assert (slow.crash_total, fast.crash_total) == (4, 7)
    assert fast.crashes == {"rear": 4, "rear_struck": 0, "side": 3}

    built = build_report(tmp_path)
    with (tmp_path / "confusion_slow.csv").open() as f:
        table = list(csv.reader(f))
    assert table == [
        ["ideal \\ chosen", "Steady motion", "Keep distance", "Overtaking"],
        ["Steady motion", "80", "0", "0"],
        ["Keep distance", "0", "57", "3"],
        ["Overtaking", "0", "9", "11"],
    ]
    with (tmp_path / "bands.csv").open() as f:
        bands = list(csv.DictReader(f))
    assert [
        (b["band"], b["correct_rate"], b["paper_correct_rate"], b["crashes"], b["paper_crashes"]) for b in bands
    ] == [
        ("slow", "0.925", "0.925", "4", "4"),
        ("fast", "0.8812", "0.881", "7", "7"),
    ]
    assert [(b["correct_rate_low"], b["correct_rate_high"]) for b in bands] == [
        ("0.8735", "0.9566"),  # Wilson 95 % interval of 148/160
        ("0.822", "0.9226"),
    ]
    assert [(b["crash_rate"], b["crash_rate_low"], b["crash_rate_high"]) for b in bands] == [
        ("0.025", "0.0098", "0.0625"),
        ("0.0437", "0.0214", "0.0875"),
    ]
    slow_km = 160 * 0.120  # 120 m per episode
    assert float(bands[0]["km"]) == pytest.approx(slow_km)
    assert float(bands[0]["crashes_per_100km"]) == pytest.approx(100 * 4 / slow_km, abs=1e-4)
    low, high = poisson_score(4, slow_km / 100)
    assert (float(bands[0]["crashes_per_100km_low"]), float(bands[0]["crashes_per_100km_high"])) == pytest.approx(
        (low, high), abs=1e-4
    )
    text = paper_summary_text(rows)
    assert "148 (92.5% [87.3–95.7])" in text  # every rate with its Wilson interval
    assert "141 (88.1% [82.2–92.3])" in text
    assert "2.5% [1.0–6.3]" in text  # crashed episodes
    assert "paper rate" in text
    assert "paper crashes" in text
    assert "paper's Table 2" in text
    assert "paper's Table 3" in text
    assert "1 episodes failed" in built.summary
    assert "FTFT-slow-x: boom" in built.summary


def test_an_unexpected_chosen_action_gets_its_own_column(tmp_path: Path) -> None:
    results = [paper_result(0, "slow", "overtaking", "overtaking"), paper_result(1, "slow", "overtaking", "")]
    write_campaign(tmp_path, results)
    m = confusion(read_episodes_csv(tmp_path / "episodes.csv"), "slow")
    assert m.cols == ("steady_motion", "keep_distance", "overtaking", "(other)")
    assert m.counts[2] == (0, 0, 1, 1)


def density_result(density: float, rep: int, crash: bool, distance_m: float, end: str) -> EpisodeResult:
    return EpisodeResult(
        kind="density",
        seed=50 + rep,
        config="",
        band="fast",
        density_veh_per_km_per_lane=density,
        perception="sensors",
        crash="rear" if crash else None,
        end_reason=end,
        sim_time_s=200.0,
        distance_m=distance_m,
        mean_speed_mps=distance_m / 200.0,
        steady_motion_time_s=100.0,
        keep_distance_time_s=60.0,
        overtaking_time_s=40.0,
        overtakes_started=3,
        overtakes_completed=2,
        overtakes_aborted=1,
        min_ttc_s=2.5 + rep,
        sumo_collisions=rep,
        labels={"campaign": "d", "episode_id": f"d{density:g}-fast-r{rep:02d}", "repetition": str(rep)},
    )


def test_density_summary_has_one_row_per_density_and_seed(tmp_path: Path) -> None:
    results = [
        density_result(20.0, 1, True, 2000.0, "crash"),
        density_result(5.0, 0, False, 2960.0, "end_of_road"),
        density_result(20.0, 0, False, 1000.0, "duration"),
    ]
    write_campaign(tmp_path, results)
    build_report(tmp_path)
    with (tmp_path / "density_summary.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [(r["density_veh_per_km_per_lane"], r["repetition"], r["seed"]) for r in table] == [
        ("5.0", "0", "50"),
        ("20.0", "0", "50"),
        ("20.0", "1", "51"),
    ]
    crashed = table[2]
    assert float(crashed["crashes_per_100km"]) == pytest.approx(50.0)  # one crash in 2 km
    assert float(crashed["keep_distance_share"]) == pytest.approx(0.3)
    assert float(crashed["mean_speed_mps"]) == pytest.approx(10.0)
    assert (crashed["overtakes_started"], crashed["overtakes_completed"], crashed["overtakes_aborted"]) == (
        "3",  # counts are integers
        "2",
        "1",
    )
    assert crashed["time_to_drive_road_s"] == ""
    assert float(table[0]["time_to_drive_road_s"]) == pytest.approx(200.0)
    assert float(crashed["min_ttc_s"]) == pytest.approx(3.5)
    assert crashed["sumo_collisions"] == "1"
    assert len(density_rows(read_episodes_csv(tmp_path / "episodes.csv"))) == 3
    five, twenty = density_pooled(read_episodes_csv(tmp_path / "episodes.csv"))
    assert (twenty["runs"], twenty["km"], twenty["crashes"]) == (2, 3.0, 1)
    assert twenty["crashes_per_100km"] == pytest.approx(100 / 3, abs=1e-3)  # 1 crash in 3 km, pooled
    low, high = poisson_score(1, 0.03)
    assert (twenty["crashes_per_100km_low"], twenty["crashes_per_100km_high"]) == pytest.approx((low, high), abs=1e-4)
    assert (twenty["crash_rate"], twenty["crash_rate_low"], twenty["crash_rate_high"]) == pytest.approx(
        (0.5, *wilson(1, 2)), abs=1e-4
    )
    assert (twenty["overtakes_started"], twenty["sumo_collisions"]) == (6, 1)
    text = density_summary_text(read_episodes_csv(tmp_path / "episodes.csv"))
    assert f"33.33 [{low:.2f}–{high:.2f}]" in text  # per 100 km, with its interval
    assert isinstance(twenty["overtakes_started"], int)
    assert (five["reached_end"], five["mean_time_to_drive_road_s"], twenty["reached_end"]) == (1, 200.0, 0)
    assert twenty["min_ttc_s"] == pytest.approx(2.5)


EVIL = '<script>alert("pwn")</script>&<img src=x onerror=alert(1)>'


def test_every_string_from_files_is_escaped(tmp_path: Path) -> None:
    results = papers_outcomes("slow", name=EVIL)[:5]
    evil_failure = failed_row(
        EpisodeSpec(config="FTFT", band="slow", labels=(("campaign", EVIL), ("episode_id", EVIL))), EVIL
    )
    write_campaign(tmp_path, results, [evil_failure])
    evil_provenance = {"git_commit": EVIL, "command_line": EVIL, "rules_file": EVIL, "road_sha256": EVIL}
    write_records(
        tmp_path, campaign={"name": EVIL, "description": EVIL, "kind": "paper", "provenance": evil_provenance}
    )
    policy = {
        "rules": EVIL,
        "fluents": ["free_N", "free_NW", "free_W", "free_SW"],
        "actions": ["steady_motion", EVIL],
        "rows": [
            {
                "state": {"free_N": True, "free_NW": True, "free_W": True, "free_SW": True},
                "action": EVIL,
                "value": EVIL,
                "q": {"steady_motion": 1.0, EVIL: EVIL},
            }
        ],
    }
    write_records(tmp_path, policy=policy)
    page = build_report(tmp_path).report.read_text()
    assert page.count("<script") == 1  # the page's own sorting script, nothing else
    assert "<img" not in page
    assert "onerror=alert" not in page.replace("onerror=alert(1)&gt;", "")
    assert "&lt;script&gt;alert(&quot;pwn&quot;)&lt;/script&gt;&amp;&lt;img src=x onerror=alert(1)&gt;" in page


def test_report_is_self_contained(tmp_path: Path) -> None:
    write_campaign(tmp_path, papers_outcomes("slow")[:20])
    page = build_report(tmp_path).report.read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", page)
    assert "<link" not in page
    assert "@import" not in page
    # our slow heatmap, the paper's Table 2, correct rate, crashes, the scenario grid, the 4 safety distributions,
    # time by stage and per episode
    assert page.count('<svg class="chart') == 11
    assert "No policy.json" in page


def test_report_command_rebuilds_from_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_campaign(tmp_path, papers_outcomes("fast")[:30])
    assert cli.main(["report", str(tmp_path)]) == 0
    first = (tmp_path / "report.html").read_text()
    assert "report: " in capsys.readouterr().out
    (tmp_path / "report.html").unlink()
    assert cli.main(["report", str(tmp_path)]) == 0
    assert (tmp_path / "report.html").read_text() == first
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "no episodes.csv here" in capsys.readouterr().err


# ----------------------------------------------------------------------------- a report worth sharing


def test_scenario_heatmap_shows_which_states_fail(tmp_path: Path) -> None:
    # The paper's slow band: TTTT 80/80 correct, FFFF 57/60, FTTT 11/20; FTFT only failed.
    failed = failed_row(EpisodeSpec(config="FTFT", band="slow", labels=(("episode_id", "FTFT-slow-x"),)), "boom")
    write_campaign(tmp_path, papers_outcomes("slow"), [failed])
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    table = scenario_table(rows)
    assert list(table["config"]) == ["FFFF", "FTFT", "FTTT", "TTTT"]  # the policy table's order
    ftft, fttt = table.iloc[1], table.iloc[2]
    assert (ftft["episodes"], ftft["ok"], ftft["failed"]) == (1, 0, 1)
    assert ftft["correct_rate"] is None or math.isnan(ftft["correct_rate"])
    assert (fttt["ok"], fttt["correct"], fttt["ideal_action"]) == (20, 11, "overtaking")
    assert (fttt["correct_low"], fttt["correct_high"]) == pytest.approx(wilson(11, 20), abs=5e-5)
    assert int(table["crashes"].sum()) == 4
    page = build_report(tmp_path).report.read_text()
    grid = page[page.index('<figure id="scenarios">') :]
    grid = grid[: grid.index("</figure>")]
    assert "FTTT Overtaking" in grid
    assert ">11/20<" in grid
    assert f"FTTT, slow band: 11 of 20 correct, {Share(11, 20).percent()}" in grid
    assert "FTFT, slow band: all 1 episodes failed" in grid
    with (tmp_path / "scenarios.csv").open() as f:
        csv_rows = {r["config"]: r for r in csv.DictReader(f)}
    assert (csv_rows["FFFF"]["ok"], csv_rows["FFFF"]["correct"]) == ("60", "57")


def with_perception(r: EpisodeResult, region_n: float, vel: float, lane: float) -> EpisodeResult:
    return dataclasses.replace(
        r,
        perception="sensors",
        occupancy_accuracy=(region_n + 3) / 4,
        occupancy_accuracy_N=region_n,
        occupancy_accuracy_NW=1.0,
        occupancy_accuracy_SW=1.0,
        occupancy_accuracy_W=1.0,
        velocity_rmse_mps=vel,
        lane_offset_rms_m=lane,
    )


def test_perception_quality_per_band_and_region(tmp_path: Path) -> None:
    slow = papers_outcomes("slow")
    results = [with_perception(slow[0], 1.0, 0.1, 0.02), with_perception(slow[1], 0.5, 0.3, 0.04), slow[2]]
    write_campaign(tmp_path, results)
    table = perception_table(read_episodes_csv(tmp_path / "episodes.csv"))
    assert list(table.index) == ["slow"]
    slow_row = table.loc["slow"]
    assert slow_row["episodes"] == 2  # the third ran without perception figures
    assert slow_row["occupancy_accuracy_N"] == pytest.approx(0.75)
    assert slow_row["occupancy_accuracy_NW"] == pytest.approx(1.0)
    assert slow_row["worst_occupancy_accuracy"] == pytest.approx(0.875)
    assert (slow_row["velocity_rmse_mps"], slow_row["worst_velocity_rmse_mps"]) == pytest.approx((0.2, 0.3))
    assert (slow_row["lane_offset_rms_m"], slow_row["worst_lane_offset_rms_m"]) == pytest.approx((0.03, 0.04))
    page = build_report(tmp_path).report.read_text()
    section = page[page.index("<h2>Perception quality</h2>") :]
    section = section[: section.index("</table>")]
    assert "occupancy accuracy" in section
    assert all(f"<th>{r}</th>" in section for r in ("N", "NW", "SW", "W"))
    assert ">75.0%<" in section
    assert "<td>0.200</td>" in section
    write_campaign(tmp_path / "gt", slow[:3])
    assert "Perception quality" not in build_report(tmp_path / "gt").report.read_text()


def test_where_the_time_went_flags_an_episode_50x_slower_than_the_median(tmp_path: Path) -> None:
    results = papers_outcomes("slow")[:9]
    for r in results:
        r.wall_time_s, r.timings_s = 1.04, {"sumo": 0.3, "mujoco": 0.5, "perception.lanes": 0.1}
    slow = results[4]
    slow.wall_time_s, slow.timings_s = 52.0, {"sumo": 49.0, "mujoco": 0.5}
    write_campaign(tmp_path, results)
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    t = timings(rows)
    assert t["untimed"].iloc[0] == pytest.approx(0.24)  # 1.04 s wall - 0.8 s in the timed stages
    flagged = outliers(t)
    assert list(flagged["episode_id"]) == [slow.labels["episode_id"]]
    assert flagged["times_median"].iloc[0] == pytest.approx(50.0)
    assert (flagged["slowest_stage"].iloc[0], flagged["slowest_s"].iloc[0]) == ("sumo", 49.0)
    page = build_report(tmp_path).report.read_text()
    listed = page[page.index('<ul id="outliers">') :]
    listed = listed[: listed.index("</ul>")]
    assert f"<b>{slow.labels['episode_id']}</b>: 52 s, 50× the median; most of it in sumo (49 s)" in listed
    assert listed.count("<li>") == 1
    assert '<svg class="chart times"' in page
    assert "the median episode</title>" in page
    assert '<svg class="chart stages"' in page


def test_provenance_is_printed_at_the_top(tmp_path: Path) -> None:
    write_campaign(tmp_path, papers_outcomes("slow")[:4])
    assert "Provenance: not recorded in campaign.json." in build_report(tmp_path).report.read_text()
    record = provenance(rules=DEFAULT_RULES, argv=["ego-sim", "campaign", "campaigns/smoke.toml"])
    write_records(tmp_path, campaign={"name": "t", "kind": "paper", "provenance": record})
    page = build_report(tmp_path).report.read_text()
    top = page[page.index('<dl class="prov" id="provenance">') : page.index("</dl>")]
    assert page.index('id="provenance"') < page.index("<h2>")
    assert f"ego-sim</dt><dd>{record['ego_sim_version']} · commit" in top
    assert str(record["git_commit"])[:10] in top
    assert f"SUMO {record['sumo_version']}" in top
    assert f"MuJoCo {record['mujoco_version']}" in top
    assert f"ProbLog {record['problog_version']}" in top
    assert str(record["road_sha256"])[:12] in top
    assert str(record["rules_sha256"])[:12] in top
    assert "<code>ego-sim campaign campaigns/smoke.toml</code>" in top
    assert str(record["date"]) in top


def test_band_table_names_its_columns_and_a_failed_band_shows_a_dash(tmp_path: Path) -> None:
    failed = [
        failed_row(EpisodeSpec(config="FTFT", band="fast", labels=(("episode_id", f"FTFT-fast-{i}"),)), "boom")
        for i in range(3)
    ]
    write_campaign(tmp_path, papers_outcomes("slow"), failed)
    page = build_report(tmp_path).report.read_text()
    bands = page[page.index('<table id="bands">') :]
    bands = bands[: bands.index("</table>")]
    assert "<th>paper</th>" not in bands
    assert "<th>paper rate</th>" in bands
    assert "<th>paper crashes</th>" in bands
    assert 'correct rate <span class="nb">[95% CI]</span></th>' in bands
    assert '92.5% <span class="ci">[87.3–95.7]</span>' in bands  # Wilson's 95 % interval of 148/160
    fast = bands[bands.index("<td class=l>fast</td>") :]
    fast = fast[: fast.index("</tr>")]
    assert "<td><b>–</b></td>" in fast  # no successful episode: no rate
    assert "0.0%" not in fast
    bars = page[page.index('<svg class="chart bars"') :]
    bars = bars[: bars.index("</svg>")]
    assert "slow, ours: 92.5" in bars
    assert "fast, ours" not in bars  # no 0 % bar for the failed band ...
    assert ">–</text>" in bars  # ... but a dash
    with (tmp_path / "bands.csv").open() as f:
        fast_csv = next(b for b in csv.DictReader(f) if b["band"] == "fast")
    assert (fast_csv["failed"], fast_csv["correct_rate"], fast_csv["correct_rate_low"]) == ("3", "", "")


def test_nice_axes() -> None:
    assert nice_ticks(0, 45) == [0, 10, 20, 30, 40, 50]  # not 0, 11.25, 22.5, ...
    assert nice_ticks(9.4, 13.1) == [9, 10, 11, 12, 13, 14]
    assert nice_ticks(0, 1, 4) == [0, 0.25, 0.5, 0.75, 1]
    assert value_ticks([9.4, 13.1]) == [9, 10, 11, 12, 13, 14]  # not from 0 ...
    assert value_ticks([0.5, 13.1])[0] == 0  # ... unless the data come near it
    assert value_ticks([0.0, 0.0]) == [0, 0.2, 0.4, 0.6, 0.8, 1]
    assert value_ticks([0, 2], integer=True) == [0, 1, 2]
    assert log_ticks(0.3, 4.0) == [0.2, 0.5, 1, 2, 5]
    assert log_ticks(0.03, 4.0) == [0.03, 0.1, 0.3, 1, 3, 10]
    assert log_ticks(0.02, 600.0) == [0.01, 0.1, 1, 10, 100, 1000]


def test_density_plots_overlay_the_bands_with_round_ticks(tmp_path: Path) -> None:
    results = [
        dataclasses.replace(
            density_result(d, rep, False, 1500.0 + 20 * d + 100 * rep, "duration"),
            band=band,
            labels={"campaign": "d", "episode_id": f"d{d}-{band}-r{rep}", "repetition": str(rep)},
        )
        for d in (5, 20, 45)
        for band in ("slow", "fast")
        for rep in (0, 1)
    ]
    write_campaign(tmp_path, results)
    page = build_report(tmp_path).report.read_text()
    plots = re.findall(r'<svg class="chart spread".*?</svg>', page)
    assert len(plots) == len(DENSITY_METRICS)  # one plot per metric, the bands overlaid
    for plot in plots:
        if "no data" not in plot:
            assert ">slow</text>" in plot
            assert ">fast</text>" in plot
    ticks = {
        plot.split("<title>")[1].split("</title>")[0]: re.findall(r'anchor="end"[^>]*>([-0-9.]+)<', plot)
        for plot in plots
    }
    assert ticks["Mean ego speed"] == ["7", "7.5", "8", "8.5", "9", "9.5", "10", "10.5", "11", "11.5", "12"][::1] or (
        ticks["Mean ego speed"][0] != "0"
    )
    assert ticks["Mean ego speed"][0] != "0"  # 7.8 to 12 m/s: the axis fits the data
    assert ticks["Overtakes started"] == ["0", "1", "2", "3"]  # counts: whole numbers
    assert not any("11.25" in t for t in ticks.values())
    pooled = page[page.index('<table id="density"') :]
    pooled = pooled[: pooled.index("</table>")]
    headers = re.findall(r"<th[^>]*>([^<]*)</th>", pooled)
    assert "crashes per 100 km [95% CI]" in headers
    assert "mean speed [m/s]" in headers
    assert not any("_" in h for h in headers)  # readable, not column names
    first = re.findall(r"<td[^>]*>(.*?)</td>", pooled[pooled.index("<tbody>") :])[:13]
    assert first[:3] == ["5", "slow", "2"]  # density and runs as integers
    assert first[8] == "6"  # overtakes started, summed over 2 runs: an integer


def test_a_recorded_video_sits_next_to_its_episode(tmp_path: Path) -> None:
    import numpy as np

    from ego_sim.video import H264Writer

    results = papers_outcomes("slow")[:3]
    write_campaign(tmp_path, results)
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    with_video = results[1].labels["episode_id"]
    with H264Writer(tmp_path / VIDEOS_DIR / f"{with_video}.mp4", fps=10.0) as w:
        w.write(np.zeros((48, 64, 3), np.uint8))
    page = render(rows, {}, None, folder=tmp_path)
    table = page[page.index('<table id="episodes"') :]
    assert "<th class=l>video</th>" in table
    body = table[table.index("<tbody>") :]
    lines = re.findall(r"<tr>.*?</tr>", body)
    assert len(lines) == 3
    assert f'<video controls preload="none" src="videos/{with_video}.mp4">' in lines[1]
    assert "<video" not in lines[0] + lines[2]
    assert "<video" not in render(rows, {}, None)  # no folder, no videos


# ----------------------------------------------------------------------------- in a real browser

CHROMIUM = Path("/usr/bin/chromium")

browser = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium: apt-get install -y chromium"
)


def load_in_chromium(page: Path, profile: Path, *flags: str) -> tuple[str, list[str]]:
    """The DOM after the page's scripts ran, and every console message Chromium logged."""
    proc = subprocess.run(
        [
            str(CHROMIUM),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={profile}",
            "--enable-logging=stderr",
            "--v=0",
            *flags,
            "--dump-dom",
            page.resolve().as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]
    return proc.stdout, console


@pytest.mark.browser
@browser
def test_the_console_check_sees_a_broken_page(tmp_path: Path) -> None:
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><body><script>undefinedFunction();</script></body></html>")
    _, console = load_in_chromium(page, tmp_path / "profile")
    assert any("Uncaught ReferenceError" in line for line in console)


@pytest.mark.browser
@browser
def test_paper_and_density_reports_load_cleanly_and_draw(tmp_path: Path) -> None:
    paper = tmp_path / "paper"
    write_campaign(paper, papers_outcomes("slow", name=EVIL) + papers_outcomes("fast", name=EVIL))
    density = tmp_path / "density"
    write_campaign(
        density,
        [
            density_result(d, rep, d > 30 and rep == 0, 1500.0 + 10 * d, "duration")
            for d in (5, 20, 45)
            for rep in (0, 1)
        ],
    )
    # paper: 4 confusion matrices, 2 bar charts, the scenario grid, 2 timing charts; density: 11 metrics (no timings);
    # both: the 4 safety distributions
    for folder, charts in ((paper, 13), (density, 15)):
        dom, console = load_in_chromium(build_report(folder).report, tmp_path / f"profile-{folder.name}")
        assert console == []
        assert 'data-js="ready"' in dom
        assert f'data-charts="{charts}"' in dom
        assert len(re.findall(r'<svg class="chart', dom)) == charts
        assert 'id="episodes" class="sortable" data-sortable="ready"' in dom
        assert 'aria-sort="none"' in dom
        assert "<script>alert" not in dom


@pytest.mark.browser
@browser
def test_clicking_a_header_sorts_the_episode_table(tmp_path: Path) -> None:
    write_campaign(tmp_path, papers_outcomes("slow")[::16])
    page = build_report(tmp_path).report.read_text()
    # A copy of the page with one more script, run after the page's own: click "seed" twice.
    probe = """<script>
      var th = Array.prototype.find.call(document.querySelectorAll("#episodes th"),
                                         function (h) { return h.textContent === "seed"; });
      var col = th.cellIndex;
      function seeds() { return Array.prototype.map.call(document.querySelectorAll("#episodes tbody tr"),
                                                         function (r) { return r.cells[col].textContent; }).join(","); }
      th.click(); document.body.setAttribute("data-up", seeds());
      th.click(); document.body.setAttribute("data-down", seeds());
      document.body.setAttribute("data-aria", th.getAttribute("aria-sort"));
    </script></body>"""
    clicked = tmp_path / "clicked.html"
    clicked.write_text(page.replace("</body>", probe))
    dom, console = load_in_chromium(clicked, tmp_path / "profile")
    assert console == []
    seeds = sorted(int(r.seed) for r in papers_outcomes("slow")[::16])
    assert re.search(r'data-up="([0-9,]+)"', dom).group(1) == ",".join(map(str, seeds))  # type: ignore[union-attr]
    assert re.search(r'data-down="([0-9,]+)"', dom).group(1) == ",".join(map(str, seeds[::-1]))  # type: ignore[union-attr]
    assert 'data-aria="descending"' in dom


VIDEO_PROBE = """<!DOCTYPE html><html><body><video id="v" src="{src}" muted preload="auto"></video><script>
  var v = document.getElementById("v");
  function mark(k, x) {{ document.body.setAttribute("data-" + k, String(x)); }}
  v.addEventListener("loadeddata", function () {{
    mark("ready", v.readyState); mark("width", v.videoWidth); mark("height", v.videoHeight);
    v.play().then(function () {{ mark("played", "yes"); }}, function (e) {{ mark("played", e.name); }});
  }});
  v.addEventListener("error", function () {{ mark("error", v.error.code); }});
</script></body></html>"""


def play_in_chromium(video: Path, profile: Path) -> dict[str, str]:
    """The <video> element's state after Chromium loaded the file (the load event waits for its first frame)."""
    page = video.with_suffix(".html")
    page.write_text(VIDEO_PROBE.format(src=video.name))
    dom, console = load_in_chromium(page, profile, "--autoplay-policy=no-user-gesture-required")
    assert console == []
    body = re.search(r"<body([^>]*)>", dom)
    assert body is not None
    return dict(re.findall(r'data-(\w+)="([^"]*)"', body.group(1)))


@pytest.mark.browser
@browser
def test_chromium_plays_the_video_and_refuses_mp4v(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    from ego_sim.video import H264Writer

    frame = np.zeros((240, 320, 3), np.uint8)
    frame[:, :160] = (200, 40, 40)
    ours = tmp_path / "ours.mp4"
    with H264Writer(ours, fps=10.0) as w:
        for _ in range(10):
            w.write(frame)
    state = play_in_chromium(ours, tmp_path / "profile-ours")
    assert "error" not in state
    assert int(state["ready"]) >= 2  # HAVE_CURRENT_DATA: a frame is decoded
    assert (state["width"], state["height"]) == ("320", "240")
    assert state["played"] == "yes"
    # The check can fail: OpenCV's MPEG-4 Part 2, which --video wrote before, does not play.
    old = tmp_path / "mp4v.mp4"
    writer = cv2.VideoWriter(str(old), cv2.VideoWriter.fourcc(*"mp4v"), 10.0, (320, 240))
    for _ in range(10):
        writer.write(frame)
    writer.release()
    assert play_in_chromium(old, tmp_path / "profile-old") == {"error": "4"}  # MEDIA_ERR_SRC_NOT_SUPPORTED


@pytest.mark.browser
@browser
def test_the_report_does_not_scroll_sideways_in_a_700px_window(tmp_path: Path) -> None:
    failed = failed_row(EpisodeSpec(config="FTFT", band="fast", labels=(("episode_id", "FTFT-fast-x"),)), "boom " * 60)
    results = papers_outcomes("slow") + [
        density_result(d, rep, False, 1500.0, "duration") for d in (5, 20, 45) for rep in (0, 1)
    ]
    write_campaign(tmp_path, results, [failed])
    write_records(tmp_path, policy=json.loads(policy_json(DEFAULT_RULES)))
    record = provenance(rules=DEFAULT_RULES, argv=["ego-sim", "campaign", "--out", "/a/long/path/" * 12])
    write_records(tmp_path, campaign={"name": "t", "rules": str(DEFAULT_RULES), "provenance": record})
    page = build_report(tmp_path).report.read_text()
    probe = tmp_path / "probe.html"
    probe.write_text(
        page.replace(
            "</body>",
            "<script>document.body.setAttribute('data-scroll-width', document.documentElement.scrollWidth);"
            "document.body.setAttribute('data-inner-width', window.innerWidth);</script></body>",
        )
    )
    dom, console = load_in_chromium(probe, tmp_path / "profile", "--window-size=700,900")
    assert console == []
    assert 'data-inner-width="700"' in dom
    width = re.search(r'data-scroll-width="(\d+)"', dom)
    assert width is not None
    assert int(width.group(1)) <= 700


def test_report_reads_the_store_and_rewrites_its_exports(tmp_path: Path) -> None:
    write_campaign(tmp_path, papers_outcomes("slow")[:8])
    exported = (tmp_path / "episodes.csv").read_bytes()
    lines = exported.splitlines(keepends=True)
    (tmp_path / "episodes.csv").write_bytes(exported + lines[1] + lines[2][:30])  # a copied row, a cut one
    assert cli.main(["report", str(tmp_path)]) == 0
    assert (tmp_path / "episodes.csv").read_bytes() == exported
    with (tmp_path / "bands.csv").open() as f:
        assert [b["episodes"] for b in csv.DictReader(f)] == ["8"]


def test_a_crafted_band_in_the_store_names_no_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_campaign(tmp_path, papers_outcomes("slow")[:2])
    with contextlib.closing(sqlite3.connect(tmp_path / "campaign.sqlite")) as conn, conn:
        (episode, text), _ = conn.execute("SELECT episode_id, row FROM episodes").fetchall()
        row = dict(json.loads(text), band="../../escaped")
        conn.execute("UPDATE episodes SET row = ? WHERE episode_id = ?", (json.dumps(row), episode))
    before = sorted(tmp_path.parent.rglob("*"))
    assert cli.main(["report", str(tmp_path)]) == 2
    assert f"episode '{episode}': band '../../escaped' is not a band name" in capsys.readouterr().err
    assert sorted(tmp_path.parent.rglob("*")) == before
    with pytest.raises(ValueError, match="no confusion table for band"):
        confusion_file("../../escaped")
