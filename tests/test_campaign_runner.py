"""The campaign runner with the real episode (SUMO + MuJoCo, ground truth, 3 s episodes).

One reference campaign (all 16 configurations x both bands, 32 episodes) is run once on two
local workers; the other tests compare against its ``episodes.csv``: one worker, a Dask
LocalCluster, and a campaign whose worker is killed and which is then stopped with Ctrl-C
and resumed all give the same file apart from the wall-clock columns.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from ego_sim.campaign.csvfile import read_episodes_csv
from ego_sim.campaign.executors import DaskExecutor, LocalExecutor, make_executor
from ego_sim.campaign.runner import run_campaign, run_episodes
from ego_sim.campaign.spec import expand, load_spec
from ego_sim.campaign.store import stored_rows
from ego_sim.campaign.worker import run_one
from ego_sim.errors import UserError
from ego_sim.paths import DEFAULT_RULES
from ego_sim.spec import EpisodeSpec

REQUIRED_COLUMNS = (
    "campaign", "episode_id", "config", "band", "repetition", "seed", "status", "error", "ideal_action",
    "chosen_action", "correct", "crash", "crash_time_s", "sim_time_s", "wall_time_s", "distance_m",
    "occupancy_accuracy", "velocity_rmse_mps", "lane_offset_rms_m", "timings_s",
)  # fmt: skip

Episodes = Callable[[Path], list[dict[str, str]]]
WorkerPids = Callable[[int], list[int]]
StartCampaign = Callable[..., "subprocess.Popen[str]"]


@pytest.mark.slow
def test_reference_campaign_writes_every_file(reference: Path, spec_file: Path) -> None:
    episodes = expand(load_spec(spec_file))
    rows = read_episodes_csv(reference / "episodes.csv")
    assert [r["episode_id"] for r in rows] == [dict(e.labels)["episode_id"] for e in episodes]  # canonical order
    assert [r["status"] for r in rows] == ["ok"] * 32, [r["error"] for r in rows if r["error"]]
    assert set(REQUIRED_COLUMNS) <= set(rows[0])
    assert [int(r["seed"]) for r in rows] == [e.seed for e in episodes]
    assert all(r["ideal_action"] in ("steady_motion", "keep_distance", "overtaking") for r in rows)
    assert all(float(r["sim_time_s"]) > 0 and float(r["wall_time_s"]) > 0 and r["timings_s"] for r in rows)
    for name in ("report.html", "confusion_slow.csv", "confusion_fast.csv", "bands.csv", "crashes.csv",
                 "policy.json", "campaign.json", "spec.toml", "campaign.sqlite"):  # fmt: skip
        assert (reference / name).is_file(), name
    assert stored_rows(reference) == rows  # episodes.csv is the store's export
    with (reference / "bands.csv").open() as f:
        assert [b["episodes"] for b in csv.DictReader(f)] == ["16", "16"]


@pytest.mark.slow
def test_one_worker_gives_the_same_episodes(
    reference: Path, spec_file: Path, tmp_path: Path, episodes_of: Episodes
) -> None:
    run_campaign(load_spec(spec_file), tmp_path, LocalExecutor(workers=1), progress=None)
    assert episodes_of(tmp_path / "episodes.csv") == episodes_of(reference / "episodes.csv")


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_episodes(
    reference: Path, spec_file: Path, tmp_path: Path, episodes_of: Episodes
) -> None:
    pytest.importorskip("distributed", reason="--executor dask needs: pip install dask distributed")
    run_campaign(load_spec(spec_file), tmp_path, DaskExecutor(scheduler=None, workers=2), progress=None)
    assert episodes_of(tmp_path / "episodes.csv") == episodes_of(reference / "episodes.csv")


def _wait_for_rows(out: Path, n: int, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if len(stored_rows(out)) >= n:
            return
        if proc.poll() is not None:
            pytest.fail(f"campaign ended early with status {proc.returncode}")
        time.sleep(0.01)
    pytest.fail(f"{out} did not reach {n} stored episodes")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "ego_sim", "campaign", *args]


@pytest.mark.slow
def test_killed_worker_ctrl_c_and_resume(
    reference: Path,
    spec_file: Path,
    tmp_path: Path,
    episodes_of: Episodes,
    worker_pids: WorkerPids,
    start_campaign: StartCampaign,
) -> None:
    out = tmp_path / "out"
    csv_path = out / "episodes.csv"
    proc = start_campaign(str(spec_file), "--workers", "1", "--out", str(out))
    _wait_for_rows(out, 1, proc)
    # The runner hands the worker its next episode before writing a row, so the worker
    # dies holding an episode.
    (worker,) = worker_pids(proc.pid)
    os.kill(worker, signal.SIGKILL)
    _wait_for_rows(out, 3, proc)  # the campaign goes on with a new worker
    replacement = worker_pids(proc.pid)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert "--resume" in err
    rows = read_episodes_csv(csv_path)  # exported from the store when the campaign was interrupted
    assert rows == stored_rows(out)
    assert 3 <= len(rows) < 32
    failed = [r for r in rows if r["status"] != "ok"]
    assert len(failed) == 1
    assert failed[0]["error"] == "worker process died (killed by SIGKILL)"
    assert failed[0]["end_reason"] == "error: worker process died (killed by SIGKILL)"
    assert replacement
    assert replacement[0] != worker
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{pid}").exists() for pid in replacement) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(Path(f"/proc/{pid}").exists() for pid in replacement)  # Ctrl-C ends the workers too

    done = subprocess.run(
        _cli(str(spec_file), "--workers", "2", "--out", str(out), "--resume", "--retry-failed"),
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"{32 - len(rows) + 1} episodes run (0 failed), {len(rows) - 1} already done" in done.stdout
    assert "done, 0 failed, elapsed" in done.stderr
    assert "Confusion, slow band" in done.stdout
    assert episodes_of(csv_path) == episodes_of(reference / "episodes.csv")


@pytest.mark.slow
def test_an_episode_that_raises_is_recorded_and_the_others_run(tmp_path: Path) -> None:
    def episode(name: str, config: str) -> EpisodeSpec:
        return EpisodeSpec(
            config=config, band="slow", duration_s=3.0, perception="ground_truth", rules=DEFAULT_RULES,
            labels=(("campaign", "t"), ("episode_id", name), ("repetition", "0")),
        )  # fmt: skip

    episodes = [episode("a", "TTTT"), episode("b", "TTXT"), episode("c", "FTFT")]
    stats = run_episodes(episodes, tmp_path, LocalExecutor(workers=1))
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    assert [r["episode_id"] for r in rows] == ["a", "b", "c"]
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert rows[1]["error"].startswith("UserError: --config: unknown scenario 'TTXT'")
    assert (stats.ran, stats.failed) == (3, 1)
    row = run_one(episode("d", "TTXT"))
    assert row["status"] == "failed"
    assert row["episode_id"] == "d"


def test_an_existing_campaign_is_not_overwritten_or_mixed(reference: Path, spec_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    spec = load_spec(spec_file)
    with pytest.raises(UserError, match=r"already holds 32 episodes.*--resume"):
        run_campaign(spec, out, LocalExecutor(workers=1), progress=None)
    stats = run_campaign(spec, out, LocalExecutor(workers=1), resume=True, progress=None).stats
    assert (stats.ran, stats.skipped) == (0, 32)
    other = tmp_path / "other.toml"
    other.write_text(spec_file.read_text().replace("seed = 11", "seed = 12"))
    with pytest.raises(UserError, match="holds 32 episodes of another campaign; differs: seed 11 there, 12 now"):
        run_campaign(load_spec(other), out, LocalExecutor(workers=1), resume=True, progress=None)


def test_the_workers_started_for_a_refused_campaign_are_stopped(
    reference: Path, spec_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    executor = LocalExecutor(workers=2)
    with pytest.raises(UserError, match="already holds 32 episodes"):
        run_campaign(load_spec(spec_file), out, executor, progress=None)
    assert len(executor.worker_pids) == 2  # started up front, while the campaign checked its folder
    assert [pid for pid in executor.worker_pids if Path(f"/proc/{pid}").exists()] == []  # stopped and reaped


def test_executor_choices_are_checked() -> None:
    with pytest.raises(UserError, match="--scheduler only applies to --executor dask"):
        make_executor("local", workers=2, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(UserError, match="--workers: must be >= 1"):
        make_executor("local", workers=0)
    with pytest.raises(UserError, match="unknown executor 'ray'"):
        make_executor("ray", workers=1)


@pytest.mark.slow
def test_an_episode_past_its_timeout_is_killed_and_recorded(tmp_path: Path) -> None:
    episodes = [
        EpisodeSpec(
            config="FTFT",
            band="slow",
            duration_s=600.0,
            perception="ground_truth",
            rules=DEFAULT_RULES,
            labels=(("campaign", "t"), ("episode_id", name), ("repetition", "0")),
        )
        for name in ("a", "b")
    ]
    executor = LocalExecutor(workers=1, episode_timeout_s=0.5)
    stats = run_episodes(episodes, tmp_path, executor)
    rows = read_episodes_csv(tmp_path / "episodes.csv")
    assert [r["error"] for r in rows] == ["timed out after 0.5 s wall time"] * 2
    assert stats.failed == 2
    assert len(executor.worker_pids) == 2  # the killed worker was replaced for the second episode
    assert not any(Path(f"/proc/{pid}").exists() for pid in executor.worker_pids)


def test_the_workers_start_before_the_campaign_imports_its_report(tmp_path: Path) -> None:
    """The fork server's start-up (its imports, about 0.4 s) is the first thing a campaign does: pandas, which
    the report needs (about 0.3 s to import), is imported while the workers run, not before they start."""
    spec = tmp_path / "c.toml"
    spec.write_text(
        f'name = "c"\nkind = "paper"\nrules = "{DEFAULT_RULES}"\nduration_s = 2\nconfigs = ["TTTT"]\n'
        'bands = ["fast"]\nvideo = "all"\nsumo_output = "failures"\n'
    )
    code = (
        "import sys; from pathlib import Path; import ego_sim.campaign.executors as ex\n"
        "from ego_sim.campaign.runner import run_campaign; from ego_sim.campaign.spec import load_spec\n"
        "class Started(Exception): pass\n"
        "def started(self, env): raise Started('pandas' in sys.modules)\n"
        "ex._ForkServer.__init__ = started\n"
        "try: run_campaign(load_spec(Path(sys.argv[1])), Path(sys.argv[2]), ex.LocalExecutor(workers=2))\n"
        "except Started as s: print('pandas imported before the workers started:', s.args[0])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(spec), str(tmp_path / "out")], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "pandas imported before the workers started: False"
