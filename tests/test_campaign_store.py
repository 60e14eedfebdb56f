"""A campaign folder is a store: locked while a campaign writes it, never a duplicate or a cut row
counted, a resume refused when anything that determines an episode differs, and nothing written
by a campaign that is refused. Real campaigns (SUMO + MuJoCo, ground truth, 3 s episodes); the
folder of the tiny reference campaign (conftest.py) is copied where a finished one is needed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from ego_sim import cli, paths
from ego_sim.campaign.executors import Executor, LocalExecutor
from ego_sim.campaign.runner import run_campaign
from ego_sim.campaign.spec import load_spec
from ego_sim.campaign.worker import Row
from ego_sim.paths import DEFAULT_RULES
from ego_sim.spec import EpisodeSpec

Episodes = Callable[[Path], list[dict[str, str]]]
WorkerPids = Callable[[int], list[int]]
StartCampaign = Callable[..., "subprocess.Popen[str]"]

LOCK_FILE = "campaign.lock"  # the lock's pid line is the lock, not the folder's data


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file in ``folder`` and its bytes (the lock file aside)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()} | {
        LOCK_FILE: b""
    }


def csv_lines(path: Path) -> int:
    """Complete rows in an episodes.csv being written (0 while it does not exist)."""
    return max(0, path.read_bytes().count(b"\n") - 1) if path.exists() else 0


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "ego_sim", *args]


def wait_for_rows(path: Path, n: int, proc: subprocess.Popen[str], timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if csv_lines(path) >= n:
            return
        if proc.poll() is not None:
            pytest.fail(f"campaign ended early with status {proc.returncode}: {proc.communicate()[1]}")
        time.sleep(0.02)
    pytest.fail(f"{path} did not reach {n} rows")


@dataclass
class StopAfter:
    """Real episodes on ``inner``, then a Ctrl-C right after the ``n``-th row is handed back."""

    inner: Executor
    n: int
    name: str = "local"

    def run(self, episodes: Sequence[EpisodeSpec]) -> Iterator[tuple[int, Row]]:
        with contextlib.closing(iter(self.inner.run(episodes))) as rows:
            for i, item in enumerate(rows, start=1):
                yield item
                if i == self.n:
                    raise KeyboardInterrupt


def one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ----------------------------------------------------------------------------- duplicates and cut rows


@pytest.mark.slow
def test_resume_never_counts_a_duplicate_row(
    reference: Path, spec_file: Path, tmp_path: Path, episodes_of: Episodes, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    lines = (out / "episodes.csv").read_bytes().splitlines(keepends=True)
    (out / "episodes.csv").write_bytes(b"".join([*lines, lines[1]]))  # one row copied: 33 rows, 32 episodes
    assert cli.main(["campaign", str(spec_file), "--out", str(out), "--resume", "--workers", "1"]) == 0
    assert "0 episodes run (0 failed), 32 already done" in capsys.readouterr().out
    assert episodes_of(out / "episodes.csv") == episodes_of(reference / "episodes.csv")
    assert (out / "bands.csv").read_bytes() == (reference / "bands.csv").read_bytes()  # 16 and 16 episodes


@pytest.mark.slow
def test_a_cut_last_line_never_corrupts_a_resume(
    reference: Path,
    spec_file: Path,
    tmp_path: Path,
    episodes_of: Episodes,
    worker_pids: WorkerPids,
    start_campaign: StartCampaign,
) -> None:
    """SIGKILL of the parent, a row cut short at the end of episodes.csv, a Ctrl-C, then a resume:
    the same episodes as the uninterrupted reference, none lost, none glued to a cut line."""
    spec = tmp_path / "four.toml"  # four of the reference's episodes: the same ids and seeds
    spec.write_text(
        spec_file.read_text()
        .replace('configs = "all"', 'configs = ["TTTT", "FTFT", "FFTT", "TFFT"]')
        .replace('bands = ["slow", "fast"]', 'bands = ["slow"]')
    )
    out = tmp_path / "out"
    csv_path = out / "episodes.csv"
    proc = start_campaign(str(spec), "--out", str(out), "--workers", "1")
    wait_for_rows(csv_path, 1, proc)
    workers = worker_pids(proc.pid)
    proc.kill()
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 60  # an orphaned worker ends when it finds its parent gone
    while any(Path(f"/proc/{pid}").exists() for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(Path(f"/proc/{pid}").exists() for pid in workers)

    wanted = [r for r in episodes_of(reference / "episodes.csv") if r["episode_id"].endswith("-slow-r00")]
    wanted = [r for r in wanted if r["config"] in ("TTTT", "FTFT", "FFTT", "TFFT")]
    last = (reference / "episodes.csv").read_bytes().splitlines()[-1]
    with csv_path.open("ab") as f:  # as a kill in the middle of writing a row leaves it
        f.write(b"tiny,TFFT-slow-r00,0,ok,paper," + last[30:60])
    with pytest.raises(KeyboardInterrupt):
        run_campaign(load_spec(spec), out, StopAfter(LocalExecutor(workers=1), 1), resume=True, progress=None)
    stats = run_campaign(load_spec(spec), out, LocalExecutor(workers=2), resume=True, progress=None).stats
    assert stats.total == 4
    assert stats.ran >= 1
    assert episodes_of(csv_path) == sorted(wanted, key=lambda r: ["TTTT", "FTFT", "FFTT", "TFFT"].index(r["config"]))


# ----------------------------------------------------------------------------- one campaign at a time


@pytest.mark.slow
def test_a_second_campaign_into_a_running_one_is_refused_with_its_pid(
    spec_file: Path, tmp_path: Path, episodes_of: Episodes, start_campaign: StartCampaign
) -> None:
    long = tmp_path / "tiny.toml"  # the same campaign, with episodes long enough to still run while others try
    long.write_text(spec_file.read_text().replace("duration_s = 3.0", "duration_s = 60.0"))
    out = tmp_path / "out"
    proc = start_campaign(str(long), "--out", str(out), "--workers", "1")
    wait_for_rows(out / "episodes.csv", 1, proc)
    for extra in ([], ["--resume"], ["--overwrite"]):
        other = subprocess.run(
            cli_command("campaign", str(long), "--out", str(out), "--workers", "1", *extra),
            capture_output=True, text=True, timeout=120, check=False,
        )  # fmt: skip
        assert other.returncode == 2, (extra, other.stderr)
        line = one_line_error(other.stderr)
        assert f"in use by pid {proc.pid} (ego-sim campaign)" in line, line
    report = subprocess.run(cli_command("report", str(out)), capture_output=True, text=True, timeout=120)
    assert report.returncode == 2
    assert f"pid {proc.pid}" in one_line_error(report.stderr)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    rows = episodes_of(out / "episodes.csv")
    assert 1 <= len(rows) <= 32  # the first campaign's, each once
    assert len({r["episode_id"] for r in rows}) == len(rows)


# ----------------------------------------------------------------------------- what a resume compares


def _changed_road(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    road = tmp_path / "sumo_net"
    shutil.copytree(paths.SUMO_NET_DIR, road)
    vtypes = road / "vtypes.add.xml"
    vtypes.write_text(vtypes.read_text().replace("</additional>", "<!-- another road -->\n</additional>"))
    monkeypatch.setattr(paths, "SUMO_NET_DIR", road)


def _changed_rules(tmp_path: Path) -> str:
    rules = tmp_path / "driving.pl"
    rules.write_text(DEFAULT_RULES.read_text() + "\n% one more line: another program\n")
    return str(rules)


CHANGES: dict[str, tuple[str, str, str]] = {
    # name: (what the spec had, what it gets, what the refusal names)
    "duration": ("duration_s = 3.0", "duration_s = 6.0", "duration_s 3.0 there, 6.0 now"),
    "perception": ('perception = "ground_truth"', 'perception = "sensors"', "perception 'ground_truth' there"),
    "repetitions": ("repetitions = 1", "repetitions = 2", "repetitions 1 there, 2 now"),
    "configs": ('configs = "all"', 'configs = ["FTFT"]', "sweep.config ["),
    "rules": (f'rules = "{DEFAULT_RULES}"', "RULES", "the rules file's content"),
    "road": ("", "", "the road (its net, vehicle types or sources)"),
}


@pytest.mark.parametrize("change", list(CHANGES))
def test_a_resume_with_anything_changed_is_refused_and_names_it(
    change: str,
    reference: Path,
    spec_file: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    before = snapshot(out)
    old, new, named = CHANGES[change]
    if change == "road":
        _changed_road(tmp_path, monkeypatch)
    new = f'rules = "{_changed_rules(tmp_path)}"' if new == "RULES" else new
    spec = tmp_path / "tiny.toml"
    spec.write_text(spec_file.read_text().replace(old, new))
    assert cli.main(["campaign", str(spec), "--out", str(out), "--resume", "--workers", "1"]) == 2
    line = one_line_error(capsys.readouterr().err)
    assert "of another campaign" in line
    assert named in line, line
    assert snapshot(out) == before  # refused before anything in the folder was written


def test_a_resume_with_only_the_description_changed_goes_on(
    reference: Path, spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    spec = tmp_path / "moved" / "renamed.toml"  # another file, another place, another description
    spec.parent.mkdir()
    spec.write_text(spec_file.read_text() + '\ndescription = "the same episodes, described anew"\n')
    assert cli.main(["campaign", str(spec), "--out", str(out), "--resume", "--workers", "1"]) == 0
    assert "0 episodes run (0 failed), 32 already done" in capsys.readouterr().out
    assert "described anew" in (out / "campaign.json").read_text()


def test_a_refused_campaign_writes_nothing_in_the_folder(
    reference: Path, spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    before = snapshot(out)
    other = tmp_path / "other.toml"
    other.write_text(spec_file.read_text().replace("seed = 11", "seed = 12").replace('name = "tiny"', 'name = "o"'))
    broken = tmp_path / "broken.pl"
    broken.write_text("state_fluent(free_N).\nthis is not a program(\n")
    bad_rules = tmp_path / "bad_rules.toml"
    bad_rules.write_text(spec_file.read_text().replace(str(DEFAULT_RULES), str(broken)))
    for args in (
        [str(spec_file)],  # the same campaign, without --resume
        [str(other)],  # another campaign
        [str(bad_rules), "--overwrite"],  # a rules file the solver refuses: the old episodes stay
    ):
        assert cli.main(["campaign", *args, "--out", str(out), "--workers", "1"]) == 2
        one_line_error(capsys.readouterr().err)
        assert snapshot(out) == before, args


def test_a_folder_of_an_earlier_version_is_reported_but_not_resumed(
    reference: Path, spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    for name in ("campaign.sqlite", LOCK_FILE, "report.html"):  # as earlier versions left a folder
        (out / name).unlink()
    before = snapshot(out)
    assert cli.main(["campaign", str(spec_file), "--out", str(out), "--resume"]) == 2
    assert "written by an earlier ego-sim" in one_line_error(capsys.readouterr().err)
    assert snapshot(out) == before
    assert cli.main(["report", str(out)]) == 0  # read with the strict reader
    assert "Confusion, slow band" in capsys.readouterr().out
    assert (out / "report.html").is_file()
    assert not (out / "campaign.sqlite").exists()


# ----------------------------------------------------------------------------- the command's own checks


def test_out_that_is_a_file_is_refused_with_one_line(
    spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    not_a_folder = tmp_path / "results.txt"
    not_a_folder.write_text("mine\n")
    for out in (not_a_folder, not_a_folder / "sub"):
        assert cli.main(["campaign", str(spec_file), "--out", str(out)]) == 2
        line = one_line_error(capsys.readouterr().err)
        assert str(not_a_folder) in line
    assert not_a_folder.read_text() == "mine\n"


@pytest.mark.slow
def test_workers_are_capped_at_the_episodes_and_warned_above_the_cores(spec_file: Path, tmp_path: Path) -> None:
    spec = tmp_path / "two.toml"
    spec.write_text(spec_file.read_text().replace('configs = "all"', 'configs = ["FTFT"]'))
    one_core = min(os.sched_getaffinity(0))
    done = subprocess.run(
        cli_command("campaign", str(spec), "--out", str(tmp_path / "out"), "--workers", "1000"),
        capture_output=True, text=True, timeout=300, check=False,
        preexec_fn=lambda: os.sched_setaffinity(0, {one_core}),  # this campaign may use one core
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "warning: --workers 1000 starts 2 worker processes on 1 core;" in done.stderr
    assert "on 2 local workers" in done.stdout
