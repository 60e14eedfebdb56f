"""The Python API in ``ego_sim/__init__.py``: cheap to import, the real functions behind it, and
``run_campaign`` from a script that has no ``if __name__ == "__main__":`` guard."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import ego_sim
from ego_sim import paths

CHECKOUT = str(Path(ego_sim.__file__).resolve().parent.parent)


def _python(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """This interpreter on ``args``, with this checkout's ego_sim."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [CHECKOUT, os.environ.get("PYTHONPATH")])))
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300, check=False
    )


def test_importing_ego_sim_imports_nothing_else() -> None:
    done = _python("-c", "import sys, ego_sim; print(sorted(sys.modules))")
    assert done.returncode == 0, done.stderr
    loaded = set(done.stdout.strip().strip("[]").replace("'", "").split(", "))
    assert {m for m in loaded if m.startswith("ego_sim")} == {"ego_sim"}
    assert not loaded & {"numpy", "problog", "libsumo", "sumolib", "mujoco", "cv2", "sklearn", "pandas"}


def test_the_api_names_are_the_modules_own() -> None:
    from ego_sim.campaign.spec import load_spec
    from ego_sim.episode import run_episode
    from ego_sim.policy import solve
    from ego_sim.spec import EpisodeSpec

    assert (ego_sim.solve, ego_sim.EpisodeSpec, ego_sim.run_episode, ego_sim.load_spec) == (
        solve, EpisodeSpec, run_episode, load_spec,
    )  # fmt: skip
    assert {"solve", "EpisodeSpec", "run_episode", "load_spec", "run_campaign"} <= set(dir(ego_sim))
    assert set(ego_sim.__all__) <= set(dir(ego_sim))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = ego_sim.nope  # type: ignore[attr-defined]


def test_the_default_rules_file_resolves_from_any_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    rules = ego_sim.EpisodeSpec().rules
    assert rules.is_absolute()
    assert rules.is_file()
    assert rules == paths.DEFAULT_RULES
    policy = ego_sim.solve(rules)
    assert policy.action({"free_N": False, "free_NW": True, "free_SW": False, "free_W": True}) == "overtaking"


@pytest.mark.slow
def test_run_episode_from_another_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = ego_sim.run_episode(ego_sim.EpisodeSpec(config="FTFT", perception="ground_truth", duration_s=2.0))
    assert (result.ideal_action, result.end_reason) == ("overtaking", "duration")
    assert not any(tmp_path.iterdir())


# A script as a user writes it: no __main__ guard. Every line at its top level runs once per
# run of the script; the marker file counts them.
SCRIPT = """
import json
from pathlib import Path

import ego_sim
from ego_sim.campaign.csvfile import read_episodes_csv

with open("ran.txt", "a") as marker:
    marker.write("ran\\n")
outcome = ego_sim.run_campaign("{spec}", "out", workers=2, progress=None)
print(json.dumps([[r["status"], r["error"]] for r in read_episodes_csv(outcome.out_dir / "episodes.csv")]))
"""

SPEC = """
name = "unguarded"
kind = "paper"
perception = "ground_truth"
duration_s = 1.0
seed = 5
repetitions = 1
configs = ["FTFT", "TTTT"]
bands = ["slow"]
"""


@pytest.mark.slow
def test_run_campaign_from_a_script_without_a_main_guard(tmp_path: Path) -> None:
    spec = tmp_path / "unguarded.toml"
    spec.write_text(SPEC)  # no rules key: the default resolves in ego-sim's data
    script = tmp_path / "script.py"
    script.write_text(SCRIPT.format(spec=spec))
    done = _python(str(script), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.strip().splitlines()[-1]) == [["ok", ""], ["ok", ""]]
    assert (tmp_path / "ran.txt").read_text() == "ran\n"  # the workers did not run the script again
    assert (tmp_path / "out" / "report.html").is_file()
