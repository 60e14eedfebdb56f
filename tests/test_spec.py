"""The episode schema: one validator for `ego-sim run`, campaign specs and the Python API."""

from __future__ import annotations

import math
from pathlib import Path
from typing import get_args

import pytest

from ego_sim import cli, vtypes
from ego_sim.campaign.spec import load_spec
from ego_sim.campaign.worker import columns
from ego_sim.clock import Rate
from ego_sim.control.behavior import DriverConfig
from ego_sim.errors import UserError
from ego_sim.paths import SUMO_NET_DIR
from ego_sim.regions import REGIONS
from ego_sim.report.tables import CRASH_TYPES
from ego_sim.result import EpisodeResult
from ego_sim.spec import ALL_CONFIGS, BANDS, IDENTITY, EpisodeSpec, param, parameter_columns, spec_fields
from ego_sim.types import CONFIG_REGIONS, Band, CrashKind, Occupancy
from ego_sim.validate import check_spec  # fmt: skip
from ego_sim.world import CarParams

# (ego-sim run flags, the same mistake as a campaign spec line, the problem both report)
SHARED_MISTAKES = [
    (["--config", "FTFT\n"], 'config = ["FTFT\\n"]', "unknown scenario 'FTFT\\n'"),
    (["--config", "FTFT", "--duration", "inf"], "duration_s = inf", "must be finite, got inf"),
    (["--config", "FTFT", "--duration", "0"], "duration_s = 0", "must be > 0, got 0"),
    (["--config", "FTFT", "--step-length", "30"], "step_length_s = 30", "30 s is longer than duration_s 20 s"),
    (
        ["--config", "FTFT", "--step-length", "100", "--duration", "600"],
        "step_length_s = 100\nduration_s = 600",
        "10 Hz is faster than one decision per 100 s step",
    ),
    (["--config", "FTFT", "--step-length", "0.0001"], "step_length_s = 0.0001", "must be >= 0.001, got 0.0001"),
    (["--config", "FTFT", "--gamma", "1"], "gamma = 1.0", "must be < 1, got 1.0"),
    (["--config", "FTFT", "--lidar-noise", "-0.1"], "lidar_noise_std_m = -0.1", "must be >= 0, got -0.1"),
    (["--config", "FTFT", "--camera-noise", "2"], "camera_noise_std_frac = 2.0", "must be <= 1, got 2.0"),
    (["--config", "FTFT", "--camera-hz", "50"], "camera_hz = 50.0", "50 Hz is faster than one camera frame per"),
    (["--config", "FTFT", "--lidar-hz", "0"], "lidar_hz = 0.0", "must be > 0, got 0.0"),
    (["--config", "FTFT", "--band", "medium"], 'band = "medium"', "unknown speed band 'medium'"),
    (["--config", "FTFT", "--perception", "lidar"], 'perception = "lidar"', "lidar"),
    (
        ["--config", "FTFT", "--net", "no/road.net.xml"],
        'net = "no/road.net.xml"',
        "net file 'no/road.net.xml' not found",
    ),
]


@pytest.mark.parametrize(("argv", "toml", "problem"), SHARED_MISTAKES)
def test_run_and_campaign_refuse_the_same_mistakes_alike(
    argv: list[str], toml: str, problem: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["run", *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    assert problem in err, err
    spec = tmp_path / "c.toml"
    spec.write_text(f'name = "t"\n{toml}\n')
    with pytest.raises(UserError) as info:
        load_spec(spec)
    line = info.value.one_line()
    assert line.startswith(f"{spec}:"), line
    assert problem in line, line


def test_run_refuses_a_seed_sumo_cannot_take_and_outputs_in_the_wrong_place(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("")
    for argv, needle in (
        (["--seed", "4294967295"], "--seed: must be < 2147483648, got 4294967295"),
        (["--trace", str(tmp_path)], f"--trace: '{tmp_path}' is a folder"),
        (["--video", str(tmp_path)], f"--video: '{tmp_path}' is a folder"),
        (["--sumo-output", str(tmp_path / "file")], f"--sumo-output: '{tmp_path / 'file'}' is a file"),
    ):
        assert cli.main(["run", "--config", "FTFT", *argv]) == 2
        assert needle in capsys.readouterr().err


def test_every_run_flag_comes_from_the_schema() -> None:
    parser = cli.build_parser()
    run = parser.parse_args(["run", "--config", "FTFT"])
    flagged = [name for name, f in spec_fields().items() if param(f).flag]
    assert {"gamma", "net", "camera_hz", "lidar_hz", "camera_noise_std_frac", "lidar_noise_std_m"} <= set(flagged)
    defaults = {**{name: getattr(EpisodeSpec(), name) for name in flagged}, "band": "slow", "config": "FTFT"}
    assert {name: getattr(run, name) for name in flagged} == defaults


def test_check_spec_makes_values_their_type_and_refuses_what_python_callers_get_wrong() -> None:
    spec = check_spec(EpisodeSpec(duration_s=3, gamma=0))  # type: ignore[arg-type]
    assert isinstance(spec.duration_s, float)
    assert isinstance(spec.gamma, float)
    with pytest.raises(UserError, match="config: a paper episode needs a scenario code"):
        check_spec(EpisodeSpec(config=None), where=lambda name: name)
    with pytest.raises(UserError, match="density_veh_per_km_per_lane: a density episode needs a density"):
        check_spec(EpisodeSpec(kind="density"), where=lambda name: name)
    with pytest.raises(UserError, match=r"--band\.speed_mps\[1\]: must be >= 3"):
        check_spec(EpisodeSpec(band=Band("odd", (3.0, 2.0), 5.0)))


def test_a_built_in_band_may_be_given_by_name() -> None:
    assert EpisodeSpec(band="fast").band == BANDS["fast"]  # type: ignore[arg-type]
    with pytest.raises(UserError, match="band: unknown speed band 'medium'"):
        EpisodeSpec(band="medium")  # type: ignore[arg-type]


def test_episodes_csv_has_a_column_for_every_episode_parameter() -> None:
    header = columns()
    for name, f in spec_fields().items():
        if param(f).output is None:
            assert name in header, name
    assert {"band_speed_low_mps", "band_speed_high_mps", "ego_cruise_mps"} <= set(header)
    spec = EpisodeSpec(config="FTFT", band=BANDS["fast"], gamma=0.5, lidar_noise_std_m=0.3)
    row = EpisodeResult.of(spec).as_row()
    assert (row["band"], row["band_speed_high_mps"], row["ego_cruise_mps"]) == ("fast", 10.0, 13.0)
    assert (row["gamma"], row["lidar_noise_std_m"]) == (0.5, 0.3)
    assert set(parameter_columns(spec)).isdisjoint(IDENTITY)


def test_paper_protocol_defaults_live_where_they_did() -> None:
    spec = EpisodeSpec()
    assert (spec.camera_hz, spec.lidar_hz, spec.camera_noise_std_frac, spec.lidar_noise_std_m) == (10, 10, 0.05, 0.1)
    assert spec.gamma == 0.9
    assert (BANDS["slow"].speed_mps, BANDS["slow"].ego_cruise_mps) == ((3.5, 5.0), 8.0)
    assert (BANDS["fast"].speed_mps, BANDS["fast"].ego_cruise_mps) == ((5.0, 10.0), 13.0)


# ----------------------------------------------------------------------------- one home for each fact


def test_vehicle_sizes_come_from_the_vtypes_file(tmp_path: Path) -> None:
    car, ego = vtypes.car(), vtypes.ego()
    assert (car.length_m, car.width_m) == (4.5, 1.8) == (ego.length_m, ego.width_m)
    assert DriverConfig(cruise_mps=8.0).other_length_m == car.length_m
    assert (CarParams().length_m, CarParams().width_m) == (ego.length_m, ego.width_m)
    assert vtypes.read_vtypes(SUMO_NET_DIR / vtypes.VTYPE_FILE)["car"].height_m == 1.5
    (tmp_path / vtypes.VTYPE_FILE).write_text(
        '<additional><vType id="car" length="5" width="-1" height="1"/></additional>'
    )
    with pytest.raises(UserError, match="vType 'car' needs a positive width"):
        vtypes.car(tmp_path)
    with pytest.raises(UserError, match="vehicle type file not found"):
        vtypes.car(tmp_path / "nowhere")


def test_the_region_order_has_one_home() -> None:
    assert CONFIG_REGIONS == ("N", "NW", "SW", "W")
    assert set(CONFIG_REGIONS) <= set(REGIONS)
    for code in ALL_CONFIGS:
        occupancy = Occupancy.from_config(code)
        assert occupancy.config() == code
        assert list(occupancy.fluents()) == [f"free_{r}" for r in CONFIG_REGIONS]
    assert [
        f.name for f in EpisodeResult.__dataclass_fields__.values() if f.name.startswith("occupancy_accuracy_")
    ] == [f"occupancy_accuracy_{r}" for r in CONFIG_REGIONS]


def test_crash_kinds_are_the_ones_emitted_and_the_report_counts() -> None:
    assert set(get_args(CrashKind)) == {"rear", "rear_struck", "side"}
    assert get_args(CrashKind) == CRASH_TYPES


# ----------------------------------------------------------------------------- the rate helper


def test_a_rate_fires_on_every_due_step_despite_float_rounding() -> None:
    dt = 0.05
    every_step, every_other, from_one = Rate(20.0), Rate(10.0), Rate(10.0, next_s=1.0)
    fired = [[r.due(k * dt) for k in range(400)] for r in (every_step, every_other, from_one)]
    assert all(fired[0])  # sums of 0.05 drift from k * 0.05: without slack some steps are missed
    assert fired[1] == [k % 2 == 0 for k in range(400)]
    assert fired[2] == [k >= 20 and k % 2 == 0 for k in range(400)]
    assert math.isclose(every_other.next_s, 20.0)
