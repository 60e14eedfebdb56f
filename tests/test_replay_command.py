"""Any campaign row plays again from the command the report prints for it (``replay_command``)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest
from test_campaign_executors import csv_rows

from ego_sim import cli
from ego_sim.campaign.executors import LocalExecutor
from ego_sim.campaign.outputs import worth_keeping
from ego_sim.campaign.runner import run_campaign
from ego_sim.campaign.spec import load_spec
from ego_sim.errors import UserError
from ego_sim.spec import EpisodeSpec, replay_command

SPECS = {
    "density": 'name = "d"\nkind = "density"\nperception = "ground_truth"\nduration_s = 3.0\nseed = 4\n'
    'bands = ["fast"]\ndensities_veh_per_km_per_lane = [30]\n',
    "paper": 'name = "p"\nkind = "paper"\nperception = "ground_truth"\nduration_s = 3.0\nseed = 9\n'
    'bands = ["slow"]\nconfigs = ["FTFT"]\ngamma = 0.95\ndecision_hz = 5.0\n',
}


def test_the_command_of_a_spec_names_only_what_differs_from_the_defaults() -> None:
    assert (
        replay_command(EpisodeSpec(config="FTFT", seed=3, band="fast"))
        == "ego-sim run --seed 3 --config FTFT --band fast"
    )
    density = EpisodeSpec(kind="density", config=None, density_veh_per_km_per_lane=30.0, band="fast", seed=7)
    assert replay_command(density) == "ego-sim run --seed 7 --band fast --density 30.0"


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(SPECS))
def test_a_campaign_row_plays_again_from_its_command(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec_file = tmp_path / f"{kind}.toml"
    spec_file.write_text(SPECS[kind])
    out = tmp_path / "out"
    run_campaign(load_spec(spec_file), out, LocalExecutor(workers=1), progress=None)
    (row,) = csv_rows(out / "episodes.csv")
    assert row["status"] == "ok", row["error"]
    command = replay_command(row)
    assert command in (out / "report.html").read_text().replace("&#x27;", "'")  # the report prints it
    words = shlex.split(command)
    assert words[:2] == ["ego-sim", "run"]
    capsys.readouterr()
    assert cli.main([*words[1:], "--json"]) == 0
    played = json.loads(capsys.readouterr().out)
    for key in ("kind", "config", "band", "seed", "chosen_action", "crash", "end_reason"):
        assert str(played[key] if played[key] is not None else "") == row[key], key
    assert played["sim_time_s"] == pytest.approx(float(row["sim_time_s"]))
    assert played["distance_m"] == pytest.approx(float(row["distance_m"]), abs=1e-3)
    assert str(played["density_veh_per_km_per_lane"] or "") == row["density_veh_per_km_per_lane"]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("choice", "kept"), [("all", ["FTFT-slow-r00", "TTTT-slow-r00"]), ("failures", []), ("none", [])]
)
def test_a_campaign_writes_sumo_outputs_per_episode(choice: str, kept: list[str], tmp_path: Path) -> None:
    spec_file = tmp_path / "s.toml"
    spec_file.write_text(
        f'name = "s"\nkind = "paper"\nperception = "ground_truth"\nduration_s = 1.0\nsumo_output = "{choice}"\n'
        'bands = ["slow"]\nconfigs = ["FTFT", "TTTT"]\n'
    )
    out = tmp_path / "out"
    run_campaign(load_spec(spec_file), out, LocalExecutor(workers=1), progress=None)
    assert [r["status"] for r in csv_rows(out / "episodes.csv")] == ["ok", "ok"]
    folders = sorted(p.name for p in (out / "sumo").iterdir()) if (out / "sumo").exists() else []
    assert folders == kept  # "failures": none failed or crashed, so none is kept
    for name in kept:
        assert (out / "sumo" / name / "fcd.xml").is_file()
        assert (out / "sumo" / name / "replay.sumocfg").is_file()
    assert json.loads((out / "campaign.json").read_text())["sumo_output"] == choice


def test_sumo_output_must_be_a_known_choice(tmp_path: Path) -> None:
    spec_file = tmp_path / "s.toml"
    spec_file.write_text('name = "s"\nkind = "paper"\nsumo_output = "some"\n')
    with pytest.raises(UserError, match=r"s.toml:3: sumo_output: must be one of 'failures', 'all', 'none'"):
        load_spec(spec_file)


def test_failures_keeps_the_outputs_of_failed_and_crashed_episodes() -> None:
    assert worth_keeping({"status": "failed", "crash": ""})
    assert worth_keeping({"status": "ok", "crash": "rear"})
    assert not worth_keeping({"status": "ok", "crash": None})


@pytest.mark.slow
def test_the_road_length_is_a_choice(tmp_path: Path) -> None:
    from ego_sim.episode import run_episode
    from ego_sim.traffic.net import read_road, road_of_length

    assert read_road(road_of_length(600.0)).length_m == pytest.approx(600.0)
    spec = EpisodeSpec(config="TTTT", band="fast", duration_s=60.0, perception="ground_truth", road_length_m=600.0)
    result = run_episode(spec)
    assert result.end_reason == "end_of_road"  # 13 m/s for 60 s would be 780 m: the 3000 m road has not ended
    assert result.sim_time_s < 60.0
    assert result.as_row()["road_length_m"] == 600.0  # recorded in episodes.csv
    assert "--road-length 600.0" in replay_command(spec)
    with pytest.raises(UserError, match="--road-length: a road length builds its own net"):
        run_episode(EpisodeSpec(config="TTTT", road_length_m=600.0, net=road_of_length(700.0)))
