"""The local and the Dask executor give the same rows, the same timeouts and the same failure records.

Both run each episode in a fresh interpreter started with :func:`worker_env`, so a Dask worker
started by hand (``dask worker``, no single-thread settings) runs its episodes like a local one.
"""

from __future__ import annotations

import csv
import os
import tempfile
import time
from pathlib import Path

import pytest

from ego_sim.campaign import executors
from ego_sim.campaign.executors import SINGLE_THREADED_ENV, DaskExecutor, make_executor, run_in_child
from ego_sim.campaign.runner import run_campaign
from ego_sim.campaign.spec import load_spec
from ego_sim.campaign.worker import WALL_CLOCK_COLUMNS
from ego_sim.paths import DEFAULT_RULES
from ego_sim.spec import EpisodeSpec

# 120 s with sensors on take several seconds of wall time (ground truth: under one on a warm worker).
TIMEOUT_SPEC = f"""
name = "timeouts"
kind = "paper"
rules = "{DEFAULT_RULES}"
perception = "sensors"
duration_s = 120.0
seed = 5
episode_timeout_s = 1.0
configs = ["FTFT", "TTTT"]
bands = ["slow"]
"""


def csv_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file such as a campaign's ``episodes.csv``, as text."""
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _rows(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_COLUMNS} for r in csv_rows(path / "episodes.csv")]


@pytest.mark.slow
def test_a_timeout_spec_fails_alike_on_both_executors(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed", reason="--executor dask needs: pip install dask distributed")
    spec_file = tmp_path / "timeouts.toml"
    spec_file.write_text(TIMEOUT_SPEC)
    spec = load_spec(spec_file)
    local = make_executor("local", workers=1, episode_timeout_s=spec.episode_timeout_s)
    run_campaign(spec, tmp_path / "local", local, progress=None)
    # A cluster whose worker was started without the single-thread settings, as `dask worker` starts one.
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        dask = make_executor(
            "dask", workers=4, scheduler=cluster.scheduler_address, episode_timeout_s=spec.episode_timeout_s
        )
        run_campaign(spec, tmp_path / "dask", dask, progress=None)
        assert dask.workers == 1  # the cluster's worker count, not --workers
    rows = _rows(tmp_path / "local")
    assert [r["status"] for r in rows] == ["failed", "failed"]
    assert [r["error"] for r in rows] == ["timed out after 1 s wall time"] * 2
    assert _rows(tmp_path / "dask") == rows


@pytest.mark.slow
def test_the_episode_child_of_a_dask_worker_is_single_threaded(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in SINGLE_THREADED_ENV:
        monkeypatch.delenv(name, raising=False)
    spec = EpisodeSpec(config="TTTT", duration_s=0.5, perception="ground_truth", labels=(("episode_id", "a"),))
    try:
        row = run_in_child(spec, 120.0)
        assert row["status"] == "ok", row["error"]
        (child,) = executors._CHILD
        environ = dict(
            item.split("=", 1) for item in Path(f"/proc/{child.process.pid}/environ").read_text().split("\0") if item
        )
        assert {k: environ.get(k) for k in SINGLE_THREADED_ENV} == SINGLE_THREADED_ENV
        again = run_in_child(spec, 120.0)
        assert {k: v for k, v in again.items() if k not in WALL_CLOCK_COLUMNS} == {
            k: v for k, v in row.items() if k not in WALL_CLOCK_COLUMNS
        }
        assert len(executors._CHILD) == 1
        assert executors._CHILD[0] is child  # kept for the next episode
    finally:
        while executors._CHILD:
            executors._stop(executors._CHILD.pop())


def test_dask_executor_takes_the_campaign_timeout() -> None:
    pytest.importorskip("distributed", reason="--executor dask needs: pip install dask distributed")
    executor = make_executor("dask", workers=2, episode_timeout_s=7.0)
    assert isinstance(executor, DaskExecutor)
    assert executor.episode_timeout_s == 7.0


def test_a_worker_killed_mid_episode_leaves_no_temporary_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Where the parent's temporary files go, and where a worker would put its own if it inherited TMPDIR.
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    slot = executors._start_worker({**os.environ, **executors.worker_env()})
    try:
        slot.conn.send((0, EpisodeSpec(config="FTFT", duration_s=600.0, perception="ground_truth")))
        # SUMO's SSM output of the running episode, in the worker's scratch directory.
        deadline = time.monotonic() + 120.0
        while not list(tmp_path.glob("**/ego_sim_ssm_*")) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [p.parent for p in tmp_path.glob("**/ego_sim_ssm_*")] == [slot.scratch]
        slot.process.kill()  # as a timeout kills it: nothing in the worker runs after this
    finally:
        executors._stop(slot)
    assert list(tmp_path.iterdir()) == []
