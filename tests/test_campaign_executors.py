"""The local and the Dask executor give the same rows, the same timeouts and the same failure records.

Both run each episode in a fresh interpreter started with :func:`worker_env`, so a Dask worker
started by hand (``dask worker``, no single-thread settings) runs its episodes like a local one.
"""

from __future__ import annotations

import contextlib
import csv
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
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


# ----------------------------------------------------------------------------- the fork server


def _episode(name: str, duration_s: float = 3.0) -> EpisodeSpec:
    return EpisodeSpec(
        config="FTFT", band="slow", duration_s=duration_s, perception="ground_truth", rules=DEFAULT_RULES,
        labels=(("episode_id", name),),
    )  # fmt: skip


def _ours_running() -> list[int]:
    """Pids of this process's workers and fork servers still running or unreaped (their children included)."""
    me = os.getpid()
    found: dict[int, int] = {}  # pid -> parent pid
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if b"ego_sim.campaign.executors" in (entry / "cmdline").read_bytes():
                    found[int(entry.name)] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    return sorted(pid for pid, ppid in found.items() if ppid == me or found.get(ppid) == me)


def _run(executor: executors.LocalExecutor, episodes: list[EpisodeSpec]) -> list[dict[str, str]]:
    rows = dict(executor.run(episodes))
    return [{k: str(v) for k, v in rows[i].items() if k not in WALL_CLOCK_COLUMNS} for i in range(len(episodes))]


@pytest.fixture
def scratch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """This test's TMPDIR, where the workers' scratch directories go."""
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


@pytest.mark.slow
def test_forked_workers_are_replaced_after_max_episodes_and_give_the_rows_of_fresh_ones(
    scratch: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    episodes = [_episode("a"), _episode("b"), _episode("c")]
    forked = executors.LocalExecutor(workers=1, max_episodes_per_worker=1)
    rows = _run(forked, episodes)
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert len(set(forked.worker_pids)) == 3
    assert all(isinstance(p, executors._Forked) for p in forked._started)
    monkeypatch.setattr(executors, "_FORKING", False)
    fresh = executors.LocalExecutor(workers=2)
    assert _run(fresh, episodes) == rows
    assert not any(isinstance(p, executors._Forked) for p in fresh._started)
    assert _ours_running() == []
    assert list(scratch.iterdir()) == []


@pytest.mark.slow
def test_a_forked_worker_killed_mid_episode_gives_the_died_row_with_its_signal(scratch: Path) -> None:
    executor = executors.LocalExecutor(workers=1)
    executor.start_workers(2)
    (pid,) = executor.worker_pids
    assert int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1]) != os.getpid()  # the server's

    def kill_once_running() -> None:
        deadline = time.monotonic() + 120.0
        while not list(scratch.glob("**/ego_sim_ssm_*")) and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(pid, signal.SIGKILL)

    killer = threading.Thread(target=kill_once_running)
    killer.start()
    rows = _run(executor, [_episode("long", duration_s=3600.0), _episode("next")])
    killer.join()
    assert [r["error"] for r in rows] == ["worker process died (killed by SIGKILL)", ""]
    assert len(executor.worker_pids) == 2  # a new worker for the next episode
    assert _ours_running() == []
    assert list(scratch.iterdir()) == []


@pytest.mark.slow
def test_a_forked_worker_past_its_timeout_is_killed(scratch: Path) -> None:
    executor = executors.LocalExecutor(workers=1, episode_timeout_s=0.5)
    rows = _run(executor, [_episode("long", duration_s=3600.0), _episode("next")])
    assert [r["error"] for r in rows] == ["timed out after 0.5 s wall time", ""]
    assert all(isinstance(p, executors._Forked) for p in executor._started)
    assert _ours_running() == []
    assert list(scratch.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize(
    "server_code",
    [
        "import sys; sys.exit(3)",  # a server that cannot start
        # A server with a thread at fork time, which it refuses.
        "import threading, time; threading.Thread(target=time.sleep, args=(30,), daemon=True).start(); "
        + executors._SERVER_CODE,
    ],
    ids=["exits", "threads"],
)
def test_workers_start_as_fresh_interpreters_when_the_fork_server_fails(
    server_code: str, scratch: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(executors, "_SERVER_CODE", server_code)
    executor = executors.LocalExecutor(workers=2)
    executor.start_workers(3)
    rows = _run(executor, [_episode("a"), _episode("b"), _episode("c")])
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert not any(isinstance(p, executors._Forked) and p.pid is not None for p in executor._started)
    assert len(executor.worker_pids) == 2
    assert _ours_running() == []
    assert list(scratch.iterdir()) == []


@pytest.mark.slow
def test_workers_go_on_when_the_fork_server_dies(scratch: Path) -> None:
    executor = executors.LocalExecutor(workers=1, max_episodes_per_worker=1)
    executor.start_workers(2)
    (orphan,) = executor.worker_pids
    assert executor._server is not None
    executor._server.process.kill()
    rows = _run(executor, [_episode("a"), _episode("b")])
    assert [r["status"] for r in rows] == ["ok"] * 2  # the orphan's episode, then a fresh interpreter's
    assert orphan in executor.worker_pids
    assert not isinstance(executor._started[1], executors._Forked)
    deadline = time.monotonic() + 10.0  # the orphan ends once told to; whoever adopted it reaps it
    while Path(f"/proc/{orphan}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _ours_running() == []
    assert list(scratch.iterdir()) == []


@contextlib.contextmanager
def _one_forked_worker() -> Iterator[tuple[executors._ForkServer, executors._Forked, socket.socket]]:
    """A fork server, the worker it forked and the test's end of that worker's connection; all closed after."""
    server = executors._ForkServer({**os.environ, **executors.worker_env()})
    ours, theirs = socket.socketpair()
    try:
        process = server.fork(theirs, Path(tempfile.gettempdir()))
        theirs.close()
        assert process is not None
        yield server, process, ours
    finally:
        ours.close()
        server.close()


def test_the_fork_server_forks_with_no_thread_but_its_own() -> None:
    with _one_forked_worker() as (server, process, ours):
        assert process.pid is not None
        assert os.listdir(f"/proc/{server.process.pid}/task") == [str(server.process.pid)]
        assert os.listdir(f"/proc/{process.pid}/task") == [str(process.pid)]
        ours.close()  # the worker's connection ends: it exits
        assert process.wait(30) == 0
    assert server.process.returncode == 0


def test_a_forked_worker_collects_its_garbage_but_never_walks_the_servers_imports(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The server imports with its cyclic collector off and freezes what it imported (tens of thousands of
    objects); the worker it forks has the collector on. Its serve() here reports both and exits."""
    imports = "from ego_sim.campaign.executors import fork_server; "
    assert imports in executors._SERVER_CODE
    probe = (
        "\nfrom ego_sim.campaign import executors\n"
        "def serve(fd):\n"
        "    import gc, os\n"
        "    os.write(fd, f'{gc.isenabled()} {gc.get_freeze_count()}'.encode())\n"
        "    os._exit(0)\n"
        "executors.serve = serve\n"
    )
    monkeypatch.setattr(executors, "_SERVER_CODE", executors._SERVER_CODE.replace(imports, probe + imports))
    with _one_forked_worker() as (_, process, ours):
        enabled, frozen = ours.recv(100).decode().split()
        assert process.wait(30) == 0
    assert enabled == "True"
    assert int(frozen) > 10_000


def test_a_worker_imports_mujoco_without_a_gl_backend_and_keeps_mujoco_gl() -> None:
    """MuJoCo's own renderer (and PyOpenGL with it) is not loaded in a worker; the MUJOCO_GL the user set is
    still what the camera's context is made with (the sensor campaigns above render in such workers)."""
    code = (
        "import os, sys; from ego_sim.campaign.executors import _preimport; _preimport(); "
        "from ego_sim.sensors.camera import _gl_context_class; "
        "print(os.environ['MUJOCO_GL'], 'OpenGL' in sys.modules, _gl_context_class().__module__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env={**os.environ, "MUJOCO_GL": "egl"}, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["egl", "False", "mujoco.egl"]


def test_a_stopped_process_is_reaped_as_it_exits() -> None:
    """_join sees the exit through a pidfd (Popen.wait(timeout) would poll in growing sleeps)."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    executors._join(process, timeout_s=30)
    assert process.returncode == 0
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        executors._join(sleeper, timeout_s=0.05)  # gives up after its timeout, the process still running
        assert sleeper.returncode is None
    finally:
        sleeper.kill()
        executors._join(sleeper, timeout_s=30)
    assert sleeper.returncode == -signal.SIGKILL
