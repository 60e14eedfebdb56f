"""A campaign that sweeps episode parameters, with the real episode (SUMO + MuJoCo + ProbLog, sensors on),
and a rules file whose fluents the simulator does not perceive, refused before any episode runs (actions
no behavior carries out: tests/test_policy_sandbox.py)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from ego_sim.campaign.csvfile import read_episodes_csv
from ego_sim.campaign.executors import LocalExecutor
from ego_sim.campaign.runner import run_campaign
from ego_sim.campaign.spec import load_spec
from ego_sim.episode import rulebook_of, run_episode
from ego_sim.errors import UserError
from ego_sim.paths import DEFAULT_RULES
from ego_sim.spec import EpisodeSpec

SWEEP = f"""
name = "sweep"
rules = "{DEFAULT_RULES}"
config = "FTFT"
band = "slow"
perception = "sensors"
duration_s = 3.0
seeds = [7]
gamma = [0.5, 0.9]
lidar_noise_std_m = [0.05, 0.3]
"""

# Columns that differ between two rows of one sweep by construction (or by the machine).
OWN = {"episode_id", "gamma", "lidar_noise_std_m", "wall_time_s", "timings_s"}


@pytest.mark.slow
def test_a_campaign_sweeps_gamma_and_lidar_noise(tmp_path: Path) -> None:
    spec_path = tmp_path / "sweep.toml"
    spec_path.write_text(SWEEP)
    outcome = run_campaign(load_spec(spec_path), tmp_path / "out", LocalExecutor(workers=1), progress=None)
    rows = {r["episode_id"]: r for r in read_episodes_csv(tmp_path / "out" / "episodes.csv")}
    assert list(rows) == [
        "FTFT-slow-gamma=0.5-lidar_noise_std_m=0.05-r00",
        "FTFT-slow-gamma=0.5-lidar_noise_std_m=0.3-r00",
        "FTFT-slow-gamma=0.9-lidar_noise_std_m=0.05-r00",
        "FTFT-slow-gamma=0.9-lidar_noise_std_m=0.3-r00",
    ]
    assert all(r["status"] == "ok" for r in rows.values()), [r["error"] for r in rows.values()]
    assert [(r["gamma"], r["lidar_noise_std_m"], r["seed"]) for r in rows.values()] == [
        ("0.5", "0.05", "7"), ("0.5", "0.3", "7"), ("0.9", "0.05", "7"), ("0.9", "0.3", "7"),
    ]  # fmt: skip
    quiet, noisy = (
        rows["FTFT-slow-gamma=0.5-lidar_noise_std_m=0.05-r00"],
        rows["FTFT-slow-gamma=0.5-lidar_noise_std_m=0.3-r00"],
    )
    # The noise reaches the lidar: the same seed tracks the cars differently ...
    assert quiet["velocity_rmse_mps"] != noisy["velocity_rmse_mps"]
    # ... and both discounts give this program the same policy, so the same seed gives the same episode.
    again = rows["FTFT-slow-gamma=0.9-lidar_noise_std_m=0.05-r00"]
    assert {k: v for k, v in quiet.items() if k not in OWN} == {k: v for k, v in again.items() if k not in OWN}
    assert outcome.report.is_file()
    # The report shows the sweep: a table (and its CSV) per swept field, one row per value and band.
    page = outcome.report.read_text()
    assert "<h2>Sweep</h2>" in page
    assert "<h3>gamma</h3>" in page
    assert "<h3>lidar_noise_std_m</h3>" in page
    for rate in ("executes its policy", "decisions agreeing", "crashed", "with a conflict"):  # a plot per rate
        assert f"{rate} by lidar_noise_std_m (share)" in page
    with (tmp_path / "out" / "sweep_gamma.csv").open(newline="") as f:
        table = list(csv.DictReader(f))
    assert [(r["gamma"], r["band"], r["episodes"], r["executes_policy_n"]) for r in table] == [
        ("0.5", "slow", "2", "2"), ("0.9", "slow", "2", "2"),
    ]  # fmt: skip
    assert {r["crashes"] for r in table} == {"0"}


def test_the_policy_cache_keys_on_gamma() -> None:
    def policy(gamma: float) -> object:
        return rulebook_of(EpisodeSpec(rules=DEFAULT_RULES, gamma=gamma)).model(0).policy

    assert policy(0.5).gamma == 0.5  # type: ignore[attr-defined]
    assert policy(0.9).gamma == 0.9  # type: ignore[attr-defined]
    assert policy(0.5) is policy(0.5)


def _rules(tmp_path: Path, after: str, line: str) -> Path:
    text = DEFAULT_RULES.read_text().replace(after, f"{after}\n{line}", 1)
    path = tmp_path / "rules.pl"
    path.write_text(text)
    return path


def test_a_fluent_the_simulator_does_not_perceive_is_refused(tmp_path: Path) -> None:
    rules = _rules(tmp_path, "state_fluent(free_W).", "state_fluent(free_E).\n0.5::free_E(1) :- free_E(0).")
    with pytest.raises(UserError, match="state fluent free_E has no meaning in the built-in paper vocabulary"):
        run_episode(EpisodeSpec(config="FTFT", rules=rules))
    spec = tmp_path / "c.toml"
    spec.write_text(f'name = "c"\nrules = "{rules}"\nconfigs = ["FTFT"]\n')
    with pytest.raises(UserError, match="state fluent free_E has no meaning in the built-in paper vocabulary"):
        run_campaign(load_spec(spec), tmp_path / "out", LocalExecutor(workers=1), progress=None)
    assert not (tmp_path / "out" / "episodes.csv").exists()
