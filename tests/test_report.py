"""Reports from campaign files: the paper's tables, the density summary, and an escaped HTML page.

The rows are EpisodeResults written through the campaign's own CSV log, so these tests
read exactly what a campaign writes.
"""

from __future__ import annotations

import csv
import json
import re
import subprocess
from pathlib import Path

import pytest

from ego_sim import cli
from ego_sim.campaign.log import EpisodeLog, read_rows
from ego_sim.campaign.worker import columns, failed_row, result_row
from ego_sim.report.build import build_report
from ego_sim.report.tables import (
    PAPER_CONFUSION,
    band_summaries,
    confusion,
    density_pooled,
    density_rows,
    paper_summary_text,
)
from ego_sim.spec import EpisodeResult, EpisodeSpec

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
        density_veh_per_km_per_lane=0.0,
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


def write_campaign(out: Path, results: list[EpisodeResult], extra: list[dict[str, object]] = ()) -> None:  # type: ignore[assignment]
    out.mkdir(parents=True, exist_ok=True)
    log = EpisodeLog(out / "episodes.csv", columns(), resume=False)
    for r in results:
        log.append(result_row(r))
    for row in extra:
        log.append(row)
    log.finish([])


def test_tables_reproduce_the_papers_figures_from_the_papers_outcomes(tmp_path: Path) -> None:
    failed = failed_row(
        EpisodeSpec(config="FTFT", band="slow", labels=(("campaign", "t"), ("episode_id", "FTFT-slow-x"))), "boom"
    )
    write_campaign(tmp_path, papers_outcomes("slow") + papers_outcomes("fast"), [failed])
    rows = read_rows(tmp_path / "episodes.csv")
    assert len(rows) == 321
    for band in ("slow", "fast"):
        assert confusion(rows, band).counts == PAPER_CONFUSION[band]
    slow, fast = band_summaries(rows)
    assert (slow.band, slow.episodes, slow.ok, slow.failed, slow.correct) == ("slow", 161, 160, 1, 148)
    assert slow.correct_rate == pytest.approx(0.925)
    assert fast.correct_rate == pytest.approx(141 / 160)  # the paper rounds it to 88.1%
    assert (slow.crash_total, fast.crash_total) == (4, 7)
    assert fast.crashes == {"rear": 4, "side": 3, "other": 0}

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
    text = paper_summary_text(rows)
    assert "148 (92.5%)" in text
    assert "141 (88.1%)" in text
    assert "paper's Table 2" in text
    assert "paper's Table 3" in text
    assert "1 episodes failed" in built.summary
    assert "FTFT-slow-x: boom" in built.summary


def test_an_unexpected_chosen_action_gets_its_own_column(tmp_path: Path) -> None:
    results = [paper_result(0, "slow", "overtaking", "overtaking"), paper_result(1, "slow", "overtaking", "")]
    write_campaign(tmp_path, results)
    m = confusion(read_rows(tmp_path / "episodes.csv"), "slow")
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
        "3.0",
        "2.0",
        "1.0",
    )
    assert crashed["time_to_drive_road_s"] == ""
    assert float(table[0]["time_to_drive_road_s"]) == pytest.approx(200.0)
    assert float(crashed["min_ttc_s"]) == pytest.approx(3.5)
    assert crashed["sumo_collisions"] == "1.0"
    assert len(density_rows(read_rows(tmp_path / "episodes.csv"))) == 3
    five, twenty = density_pooled(read_rows(tmp_path / "episodes.csv"))
    assert (twenty["runs"], twenty["km"], twenty["crashes"]) == (2, 3.0, 1)
    assert twenty["crashes_per_100km"] == pytest.approx(100 / 3, abs=1e-3)  # 1 crash in 3 km, pooled
    assert (five["reached_end"], five["mean_time_to_drive_road_s"], twenty["reached_end"]) == (1, 200.0, 0)
    assert twenty["min_ttc_s"] == pytest.approx(2.5)


EVIL = '<script>alert("pwn")</script>&<img src=x onerror=alert(1)>'


def test_every_string_from_files_is_escaped(tmp_path: Path) -> None:
    results = papers_outcomes("slow", name=EVIL)[:5]
    evil_failure = failed_row(
        EpisodeSpec(config="FTFT", band="slow", labels=(("campaign", EVIL), ("episode_id", EVIL))), EVIL
    )
    write_campaign(tmp_path, results, [evil_failure])
    (tmp_path / "campaign.json").write_text(json.dumps({"name": EVIL, "description": EVIL, "kind": "paper"}))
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
    (tmp_path / "policy.json").write_text(json.dumps(policy))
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
    assert page.count('<svg class="chart') == 4  # our slow heatmap, the paper's Table 2, correct rate, crashes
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
    for folder, charts in ((paper, 6), (density, 11)):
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
