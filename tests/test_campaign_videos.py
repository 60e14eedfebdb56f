"""A campaign films the episodes worth watching: ``video = "failures"`` (the default) plays the failed and
crashed ones again with the video on, ``"all"`` films every episode as it runs, ``"none"`` none; the
report shows each video beside its episode's row. Real episodes (SUMO + MuJoCo, ground truth)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import av
import pytest

from ego_sim.campaign.executors import LocalExecutor
from ego_sim.campaign.runner import run_campaign
from ego_sim.campaign.spec import load_spec
from ego_sim.errors import UserError

# always_steady never brakes: behind the slower car of FTTT it crashes into it within the 7 s, while
# TTTT has nobody to hit.
SPEC = """name = "v"
kind = "paper"
perception = "ground_truth"
policy = "always_steady"
duration_s = 7.0
seeds = [3]
bands = ["slow"]
configs = ["FTTT", "TTTT"]
"""


def _rows(path: Path) -> dict[str, dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return {r["episode_id"]: r for r in csv.DictReader(f)}


def _campaign(tmp_path: Path, video: str | None) -> Path:
    spec_file = tmp_path / "v.toml"
    spec_file.write_text(SPEC + (f'video = "{video}"\n' if video is not None else ""))
    out = tmp_path / "out"
    run_campaign(load_spec(spec_file), out, LocalExecutor(workers=1), progress=None)
    return out


def _videos(out: Path) -> list[str]:
    return sorted(p.stem for p in (out / "videos").glob("*.mp4")) if (out / "videos").exists() else []


@pytest.mark.slow
def test_failures_is_the_default_and_films_the_crashed_episode_only(tmp_path: Path) -> None:
    out = _campaign(tmp_path, None)
    rows = _rows(out / "episodes.csv")
    assert rows["FTTT-slow-r00"]["crash"] == "rear"
    assert rows["TTTT-slow-r00"]["crash"] == ""
    assert _videos(out) == ["FTTT-slow-r00"]
    with av.open(str(out / "videos" / "FTTT-slow-r00.mp4")) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = sum(1 for _ in container.decode(stream))
    # The camera's 10 Hz up to the crash: the second play crashed when the first did.
    assert frames == pytest.approx(10 * float(rows["FTTT-slow-r00"]["crash_time_s"]), abs=2)
    page = (out / "report.html").read_text()
    assert 'src="videos/FTTT-slow-r00.mp4"' in page
    assert 'src="videos/TTTT-slow-r00.mp4"' not in page
    record = json.loads((out / "campaign.json").read_text())
    assert record["video"] == "failures"
    # ... and campaign.json says what produced it, which the report prints at its top.
    assert record["provenance"]["sumo_version"].startswith("1.28")
    assert len(record["provenance"]["rules_sha256"]) == 64
    assert record["provenance"]["sumo_version"] in page


@pytest.mark.slow
@pytest.mark.parametrize(("choice", "filmed"), [("all", ["FTTT-slow-r00", "TTTT-slow-r00"]), ("none", [])])
def test_all_films_every_episode_and_none_films_none(choice: str, filmed: list[str], tmp_path: Path) -> None:
    out = _campaign(tmp_path, choice)
    assert _videos(out) == filmed


def test_video_must_be_a_known_choice(tmp_path: Path) -> None:
    spec_file = tmp_path / "v.toml"
    spec_file.write_text('name = "v"\nkind = "paper"\nvideo = "crashes"\n')
    with pytest.raises(UserError, match=r"v.toml:3: video: must be one of 'failures', 'all', 'none'"):
        load_spec(spec_file)
