"""Fixtures shared by the episode tests."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from ego_sim.cli import main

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
