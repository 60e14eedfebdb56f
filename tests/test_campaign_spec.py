"""Campaign specs: the shipped TOML files, expansion into episodes, and one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from ego_sim import cli
from ego_sim.campaign.spec import expand, load_spec
from ego_sim.errors import UserError
from ego_sim.paths import CAMPAIGNS_DIR, DEFAULT_RULES
from ego_sim.seeding import derive_seed
from ego_sim.spec import ALL_CONFIGS


def _labels(episode: object) -> dict[str, str]:
    return dict(episode.labels)  # type: ignore[attr-defined]


def test_paper_campaign_is_the_papers_protocol() -> None:
    spec = load_spec(CAMPAIGNS_DIR / "paper.toml")
    episodes = expand(spec)
    assert spec.kind == "paper"
    assert spec.template.perception == "sensors"
    assert len(episodes) == 320 == spec.n_episodes
    assert {e.config for e in episodes} == set(ALL_CONFIGS)
    for band in ("slow", "fast"):
        for config in ALL_CONFIGS:
            assert sum(1 for e in episodes if e.band.name == band and e.config == config) == 10
    ids = [_labels(e)["episode_id"] for e in episodes]
    assert len(set(ids)) == 320
    assert len({e.seed for e in episodes}) == 320  # 31-bit crc seeds: no collision among these
    assert all(e.rules == DEFAULT_RULES.resolve() for e in episodes)
    assert all(e.perception == "sensors" and e.duration_s == spec.template.duration_s for e in episodes)


def test_episode_seeds_derive_from_campaign_seed_and_identity() -> None:
    spec = load_spec(CAMPAIGNS_DIR / "paper.toml")
    first, again = expand(spec), expand(load_spec(CAMPAIGNS_DIR / "paper.toml"))
    assert first == again
    e = next(e for e in first if _labels(e)["episode_id"] == "FTFT-fast-r03")
    assert (e.config, e.band.name, _labels(e)["repetition"]) == ("FTFT", "fast", "3")
    assert e.seed == derive_seed(spec.seed, "paper", "FTFT", "fast", 3)
    assert _labels(e)["campaign"] == "paper"


def test_density_and_smoke_campaigns() -> None:
    density = load_spec(CAMPAIGNS_DIR / "density.toml")
    assert density.kind == "density"
    assert len(density.values("density_veh_per_km_per_lane")) >= 5
    episodes = expand(density)
    assert len(episodes) == density.n_episodes
    assert all(e.kind == "density" and e.config is None and e.density_veh_per_km_per_lane for e in episodes)
    assert {_labels(e)["episode_id"] for e in episodes} >= {"d5-fast-r00", "d60-fast-r02"}

    smoke = load_spec(CAMPAIGNS_DIR / "smoke.toml")
    assert smoke.template.perception == "ground_truth"
    assert smoke.n_episodes <= 10
    assert smoke.template.duration_s <= 5


def _write(tmp_path: Path, body: str) -> Path:
    (tmp_path / "mine.pl").write_text("% rules\n")
    path = tmp_path / "c.toml"
    path.write_text('name = "t"\nrules = "mine.pl"\n' + body)
    return path


def test_rules_path_relative_to_the_spec(tmp_path: Path) -> None:
    spec = load_spec(_write(tmp_path, 'configs = ["TTTT"]\nbands = ["slow"]\n'))
    assert spec.template.rules == (tmp_path / "mine.pl").resolve()
    assert [e.config for e in expand(spec)] == ["TTTT"]


def test_explicit_seeds_are_used_as_given(tmp_path: Path) -> None:
    spec = load_spec(_write(tmp_path, 'configs = ["FTFT"]\nbands = ["slow"]\nseeds = [7, 9]\n'))
    assert [e.seed for e in expand(spec)] == [7, 9]
    assert spec.repetitions == 2


@pytest.mark.parametrize(
    ("body", "line", "field", "problem"),
    [
        ("duraton_s = 3\n", 3, "duraton_s", "unknown key 'duraton_s'"),
        ('\nduration_s = "3"\n', 4, "duration_s", "must be a number, got a string '3'"),
        ("duration_s = -1.0\n", 3, "duration_s", "must be > 0"),
        ("repetitions = 0\n", 3, "repetitions", "must be >= 1"),
        ("repetitions = true\n", 3, "repetitions", "must be an integer, got a boolean"),
        ('configs = ["TTTT", "FTXT"]\n', 3, "configs[1]", "unknown scenario 'FTXT'"),
        ('configs = ["TTTT", "TTTT"]\n', 3, "configs[1]", "listed twice"),
        ('bands = ["slow", "medium"]\n', 3, "bands[1]", "unknown speed band 'medium'"),
        ('kind = "sweep"\n', 3, "kind", "must be one of 'paper', 'density'"),
        ('perception = "lidar"\n', 3, "perception", "must be one of 'sensors', 'ground_truth'"),
        ("repetitions = 2\nseeds = [1]\n", 4, "seeds", "either 'repetitions' or 'seeds'"),
        ("densities_veh_per_km_per_lane = [5]\n", 3, "densities_veh_per_km_per_lane", "only a density campaign"),
        (
            'kind = "density"\ndensities_veh_per_km_per_lane = [5, 0]\n',
            4,
            "densities_veh_per_km_per_lane[1]",
            "must be > 0",
        ),
        ("decision_hz = 50.0\n", 3, "decision_hz", "faster than one decision per 0.05 s step"),
        ("bands = []\n", 3, "bands", "must not be empty"),
    ],
)
def test_mistakes_get_one_line_with_file_line_field_and_problem(
    tmp_path: Path, body: str, line: int, field: str, problem: str
) -> None:
    path = _write(tmp_path, body)
    with pytest.raises(UserError) as info:
        load_spec(path)
    text = info.value.one_line()
    assert "\n" not in text
    assert text.startswith(f"{path}:{line}: {field}: "), text
    assert problem in text


def test_missing_rules_file_and_bad_toml(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('name = "t"\nrules = "nowhere.pl"\n')
    with pytest.raises(UserError, match=r"c\.toml:2: rules: rules file 'nowhere.pl' not found"):
        load_spec(path)
    path.write_text('name = "t"\nduration_s = = 3\n')
    with pytest.raises(UserError, match=r"c\.toml: not valid TOML: .*line 2"):
        load_spec(path)
    path.write_text('name = "a b/c"\n')
    with pytest.raises(UserError, match=r"c\.toml:1: name: 'a b/c' is not a usable folder name"):
        load_spec(path)
    with pytest.raises(UserError, match="campaign spec not found"):
        load_spec(tmp_path / "none.toml")


def test_cli_reports_a_bad_spec_on_one_line_with_status_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, "seed = -3\n")
    assert cli.main(["campaign", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"ego-sim campaign: {path}:3: seed: must be >= 0, got -3")
    assert not (tmp_path / "out").exists()
