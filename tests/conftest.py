"""Fixtures shared by the episode and campaign tests."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

from ego_sim.campaign.executors import LocalExecutor
from ego_sim.campaign.runner import run_campaign
from ego_sim.campaign.spec import load_spec
from ego_sim.campaign.worker import WALL_CLOCK_COLUMNS
from ego_sim.cli import main
from ego_sim.paths import DEFAULT_RULES

RunTwice = Callable[[Sequence[str]], tuple[list[dict[str, object]], list[bytes]]]


@pytest.fixture
def run_twice(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> RunTwice:
    """``ego-sim run ARGS --json --trace ...`` twice: the two JSON results (wall time dropped) and traces."""

    def run(args: Sequence[str]) -> tuple[list[dict[str, object]], list[bytes]]:
        outs, traces = [], []
        for i in range(2):
            trace = tmp_path / f"t{i}.csv"
            assert main(["run", *args, "--json", "--trace", str(trace)]) == 0
            out = json.loads(capsys.readouterr().out)
            out.pop("wall_time_s")
            outs.append(out)
            traces.append(trace.read_bytes())
        return outs, traces

    return run


# A campaign of every configuration in both bands, 32 ground-truth episodes of 3 s.
TINY_SPEC = f"""
name = "tiny"
kind = "paper"
rules = "{DEFAULT_RULES}"
perception = "ground_truth"
duration_s = 3.0
seed = 11
repetitions = 1
configs = "all"
bands = ["slow", "fast"]
"""


@pytest.fixture(scope="session")
def spec_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "tiny.toml"
    path.write_text(TINY_SPEC)
    return path


@pytest.fixture(scope="session")
def reference(spec_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder of the tiny campaign run once, uninterrupted, on two local workers."""
    out = tmp_path_factory.mktemp("reference")
    run_campaign(load_spec(spec_file), out, LocalExecutor(workers=2), progress=None)
    return out


def without_wall_clock(path: Path) -> list[dict[str, str]]:
    """An ``episodes.csv`` as a plain CSV reader sees it, without the columns that depend on the machine."""
    with path.open(newline="", encoding="utf-8") as f:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK_COLUMNS} for r in csv.DictReader(f)]


@pytest.fixture
def episodes_of() -> Callable[[Path], list[dict[str, str]]]:
    """:func:`without_wall_clock`, for test modules."""
    return without_wall_clock


def spawned_children(parent: int) -> list[int]:
    """Pids of the campaign worker processes of ``parent``: started by it, or forked by its fork server."""
    processes = {}  # pid -> (parent pid, command line)
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            processes[int(entry.name)] = (ppid, (entry / "cmdline").read_bytes())
        except (OSError, IndexError, ValueError):
            continue
    servers = {pid for pid, (ppid, cmdline) in processes.items() if ppid == parent and b"import fork_server" in cmdline}
    return sorted(
        pid
        for pid, (ppid, cmdline) in processes.items()
        if (ppid == parent and b"executors import serve" in cmdline) or ppid in servers
    )


@pytest.fixture
def worker_pids() -> Callable[[int], list[int]]:
    """:func:`spawned_children`, for test modules."""
    return spawned_children


StartCampaign = Callable[..., "subprocess.Popen[str]"]


@pytest.fixture
def start_campaign() -> Iterator[StartCampaign]:
    """Start ``ego-sim campaign ARGS`` as a process of its own; one still running at the test's end is killed."""
    started: list[subprocess.Popen[str]] = []

    def start(*args: str) -> subprocess.Popen[str]:
        # A test suite run from a background job (``... &`` in a script) has SIGINT ignored, and an ignored
        # signal stays ignored across exec: the campaign would not see the Ctrl-C these tests send it. A
        # handled signal is reset to its default at exec, so the campaign starts as from a terminal.
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "ego_sim", "campaign", *args],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
            )  # fmt: skip
        finally:
            signal.signal(signal.SIGINT, previous)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
