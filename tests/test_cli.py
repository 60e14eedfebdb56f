"""The ``ego-sim`` command as a user meets it: exit statuses, one-line failures, help texts, logging."""

from __future__ import annotations

import argparse
import io
import time
from pathlib import Path

import pytest
from test_campaign_executors import TIMEOUT_SPEC, csv_rows

import ego_sim
from ego_sim import cli
from ego_sim.campaign.runner import Progress
from ego_sim.spec import ALL_CONFIGS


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
    spec = tmp_path / "timeouts.toml"
    spec.write_text(TIMEOUT_SPEC)  # 1 s timeouts: both episodes fail
    out = tmp_path / "out"
    status = cli.main(["campaign", str(spec), "--out", str(out), "--workers", "1"])
    _, err = capsys.readouterr()
    assert status == 1
    assert "ego-sim campaign: 2 episodes failed" in err
    assert "played again" not in err  # a timed-out episode is not filmed: it would only time out again
    assert [r["status"] for r in csv_rows(out / "episodes.csv")] == ["failed", "failed"]
    assert (out / "report.html").is_file()
    # A resume that leaves the failed episodes alone still ends with 1: the campaign holds failures.
    assert cli.main(["campaign", str(spec), "--out", str(out), "--workers", "1", "--resume"]) == 1
    assert "2 episodes failed" in capsys.readouterr().err


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as stop:
        cli.main([*argv, "--help"])
    assert stop.value.code == 0
    return capsys.readouterr().out


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert capsys.readouterr().out.strip() == f"ego-sim {ego_sim.__version__}"


@pytest.mark.parametrize("command", list(cli.COMMANDS))
def test_every_help_shows_defaults_examples_and_logging(capsys: pytest.CaptureFixture[str], command: str) -> None:
    text = _help(capsys, command)
    assert "examples:\n  ego-sim " + command in text
    assert "-v, --verbose" in text
    assert "--log-file FILE" in text
    assert "(default: (default" not in text
    assert "(default " not in text.replace("(default: ", "")  # one style: argparse's
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    for action in sub._actions:
        if action.default not in (None, False, argparse.SUPPRESS) and action.help:
            assert f"(default: {action.default})" in " ".join(sub.format_help().split()), action.dest


@pytest.mark.parametrize("command", ["policy", "run", "campaign"])
def test_run_and_campaign_help_list_the_16_scenario_codes(capsys: pytest.CaptureFixture[str], command: str) -> None:
    text = _help(capsys, command)
    assert all(code in text for code in ALL_CONFIGS)


def test_run_help_has_choices_and_file_metavars(capsys: pytest.CaptureFixture[str]) -> None:
    text = _help(capsys, "run")
    assert "--band {slow,fast}" in text
    assert "--perception {sensors,ground_truth}" in text
    for flag in ("--rules FILE", "--net FILE", "--trace FILE", "--video FILE", "--sumo-output DIR"):
        assert flag in text
    campaign = _help(capsys, "campaign")
    assert "--out DIR" in campaign
    assert "--resume" in campaign
    assert "--out DIR: run only the episodes missing" in " ".join(campaign.split())


def test_top_level_help_is_written_for_users(capsys: pytest.CaptureFixture[str]) -> None:
    text = _help(capsys)
    assert text.count("``") == 0  # no reStructuredText
    assert "Does a logic-MDP driving policy pick the right manoeuvre in traffic" in " ".join(text.split())


def test_verbose_and_log_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(cli.VERBOSE_ENV, "0")  # restored afterwards: campaign workers read it
    log_file = tmp_path / "logs" / "ego-sim.log"
    argv = ["run", "--config", "TTTT", "--perception", "ground_truth", "--duration", "0.2"]
    assert cli.main([*argv, "--log-file", str(log_file)]) == 0
    assert "info:" not in capsys.readouterr().err  # quiet by default
    logged = log_file.read_text()
    assert "running ego-sim run --config TTTT" in logged
    assert "--no-warnings true" in logged  # SUMO's warnings are off without -v
    assert cli.main([*argv, "-v"]) == 0
    assert "ego-sim run: info: running ego-sim run --config TTTT" in capsys.readouterr().err
    assert cli.main([*argv, "-vv", "--log-file", str(log_file)]) == 0
    assert "--no-warnings false" in log_file.read_text()  # from -v on, SUMO prints its warnings
    assert cli.os.environ[cli.VERBOSE_ENV] == "2"  # what a campaign's workers read
    cli.sumo_warnings_follow(0)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_line_moves_between_episodes() -> None:
    stream = _Terminal()
    bar = Progress(3, stream, title="t", tick_s=0.01)
    bar.start_line()
    try:
        deadline = time.monotonic() + 30
        while stream.getvalue().count("\r") < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        bar.close()
    assert stream.getvalue().count("\r") >= 3  # redrawn with no episode finished
    assert "0/3 done" in stream.getvalue()
