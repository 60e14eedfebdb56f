"""The ``ego-sim`` command as a user meets it: exit statuses, one-line failures, help texts, logging."""

from __future__ import annotations

from pathlib import Path

import pytest

from ego_sim import cli
from ego_sim.campaign.log import read_rows
from ego_sim.paths import DEFAULT_RULES

FAILING_SPEC = f"""
name = "failing"
kind = "paper"
rules = "{DEFAULT_RULES}"
perception = "ground_truth"
duration_s = 120.0
seed = 5
episode_timeout_s = 1.0
configs = ["FTFT", "TTTT"]
bands = ["slow"]
"""


@pytest.mark.slow
def test_a_ground_truth_run_writes_its_video(tmp_path: Path) -> None:
    av = pytest.importorskip("av")
    video = tmp_path / "gt.mp4"
    argv = ["run", "--config", "FTFT", "--perception", "ground_truth", "--duration", "2", "--video", str(video)]
    assert cli.main(argv) == 0
    with av.open(str(video)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert sum(1 for _ in container.decode(stream)) == 20  # 2 s of a 10 Hz camera


def test_a_run_ending_in_an_error_exits_1_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    argv = ["run", "--config", "FTFT", "--perception", "ground_truth", "--duration", "0.5"]
    status = cli.main([*argv, "--trace", str(blocker / "trace.csv"), "--json"])
    out, err = capsys.readouterr()
    assert status == 1
    assert '"end_reason": "error: ' in out  # the summary is still printed
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("ego-sim run: the episode ended with an error: ")


@pytest.mark.slow
def test_a_campaign_whose_episodes_failed_exits_1_after_writing_everything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = tmp_path / "failing.toml"
    spec.write_text(FAILING_SPEC)
    out = tmp_path / "out"
    status = cli.main(["campaign", str(spec), "--out", str(out), "--workers", "1"])
    _, err = capsys.readouterr()
    assert status == 1
    assert "ego-sim campaign: 2 of 2 episodes failed" in err
    assert [r["status"] for r in read_rows(out / "episodes.csv")] == ["failed", "failed"]
    assert (out / "report.html").is_file()
