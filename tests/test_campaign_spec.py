"""Campaign specs: the shipped TOML files, expansion into episodes, and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ego_sim import cli
from ego_sim.campaign.runner import spec_record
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
        # custom bands, and the episode template checked by the schema
        ("[bands.slow]\nspeed_mps = [1, 3]\nego_cruise_mps = 5\n", 3, "bands.slow", "'slow' is a built-in band"),
        ("[bands.crawl]\nspeed_mps = [3, 1]\nego_cruise_mps = 5\n", 4, "bands.crawl.speed_mps[1]", "must be >= 3"),
        ("[bands.crawl]\nspeed_mps = [1]\nego_cruise_mps = 5\n", 4, "bands.crawl.speed_mps", "must be [low, high]"),
        ("[bands.crawl]\nspeed_mps = [1, 3]\nego_cruise_mps = 0\n", 5, "bands.crawl.ego_cruise_mps", "must be > 0"),
        ("[bands.crawl]\nspeed_mps = [1, 3]\n", 3, "bands.crawl", "missing 'ego_cruise_mps'"),
        ("[bands.crawl]\nspeed_mps = [1, 3]\nego_cruise_mps = 5\nspeed = 2\n", 6, "bands.crawl.speed", "unknown key"),
        ('[bands."a-b"]\nspeed_mps = [1, 3]\nego_cruise_mps = 5\n', 3, "bands.a-b", "not a usable band name"),
        ('band = "crawl"\n', 3, "band", "unknown speed band 'crawl'"),
        ("gamma = 1.5\n", 3, "gamma", "must be < 1, got 1.5"),
        ("gamma = [0.5, 1.5]\n", 3, "gamma[1]", "must be < 1, got 1.5"),
        ("gamma = []\n", 3, "gamma", "must not be empty"),
        ("gamma = [0.5, 0.5]\n", 3, "gamma[1]", "0.5 is listed twice"),
        ("gamma = [0.1, 0.100000001]\n", 3, "gamma[1]", "gives the same episode id '0.1'"),
        ("camera_hz = [10, 40]\n", 3, "camera_hz", "40 Hz is faster than one camera frame per 0.05 s step"),
        ('kind = ["paper"]\n', 3, "kind", "cannot be swept"),
        ('trace_path = "t.csv"\n', 3, "trace_path", "unknown key 'trace_path'"),
        ("lidar_noise = 0.2\n", 3, "lidar_noise", "did you mean 'lidar_noise_std_m'?"),
        ('net = "nowhere.net.xml"\n', 3, "net", "net file 'nowhere.net.xml' not found"),
        ('config = "FTFT"\nconfigs = ["TTTT"]\n', 4, "configs", "give either 'config' or 'configs'"),
        ('configs = ["FTFT\\n"]\n', 3, "configs[0]", "unknown scenario 'FTFT\\n'"),
        ("seeds = [4294967295]\n", 3, "seeds[0]", "must be < 2147483648"),
        ("repetitions = 100000000000\n", 3, "repetitions", "more than the limit of 10000000"),
        ("step_length_s = 0.0005\n", 3, "step_length_s", "must be >= 0.001"),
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


# ----------------------------------------------------------------------------- template and sweeps


def test_the_paper_campaigns_seeds_are_those_of_the_baseline() -> None:
    """The first episodes' seeds as the paper campaign has always given them (reports/paper/episodes.csv)."""
    seeds = {_labels(e)["episode_id"]: e.seed for e in expand(load_spec(CAMPAIGNS_DIR / "paper.toml"))}
    assert seeds["FFFF-slow-r00"] == 1620658989


SWEEP = """\
configs = ["FTFT", "TTTT"]
bands = ["fast"]
repetitions = 2
seed = 5
gamma = [0.5, 0.9]
lidar_noise_std_m = [0.1, 0.3]
duration_s = 8
"""


def test_a_list_sweeps_a_field_and_names_the_episode(tmp_path: Path) -> None:
    spec = load_spec(_write(tmp_path, SWEEP))
    episodes = expand(spec)
    assert spec.n_episodes == len(episodes) == 2 * 1 * 2 * 2 * 2
    assert [name for name, _ in spec.sweep] == ["band", "config", "gamma", "lidar_noise_std_m"]
    assert spec.values("gamma") == (0.5, 0.9)
    assert spec.values("duration_s") == (8.0,)
    first = episodes[0]
    assert _labels(first)["episode_id"] == "FTFT-fast-gamma=0.5-lidar_noise_std_m=0.1-r00"
    assert (first.gamma, first.lidar_noise_std_m, first.duration_s, first.band.name) == (0.5, 0.1, 8.0, "fast")
    assert first.seed == derive_seed(5, "paper", "FTFT", "fast", "gamma=0.5", "lidar_noise_std_m=0.1", 0)
    # canonical order: band, cell, the swept fields in EpisodeSpec order, repetition
    ids = [_labels(e)["episode_id"] for e in episodes]
    assert ids[:3] == [
        "FTFT-fast-gamma=0.5-lidar_noise_std_m=0.1-r00",
        "FTFT-fast-gamma=0.5-lidar_noise_std_m=0.1-r01",
        "FTFT-fast-gamma=0.5-lidar_noise_std_m=0.3-r00",
    ]
    assert len(set(ids)) == len(ids)
    assert len({e.seed for e in episodes}) == len(episodes)


def test_a_field_set_once_changes_neither_ids_nor_seeds(tmp_path: Path) -> None:
    plain = expand(load_spec(_write(tmp_path, 'configs = ["FTFT"]\nseed = 3\n')))
    once = expand(load_spec(_write(tmp_path, 'configs = ["FTFT"]\nseed = 3\ngamma = 0.5\nlidar_hz = 5.0\n')))
    assert [(_labels(e)["episode_id"], e.seed) for e in once] == [(_labels(e)["episode_id"], e.seed) for e in plain]
    assert {(e.gamma, e.lidar_hz) for e in once} == {(0.5, 5.0)}


def test_singular_and_plural_keys_are_the_same_field(tmp_path: Path) -> None:
    old = load_spec(_write(tmp_path, 'configs = ["FTFT", "TTTT"]\nbands = ["slow"]\n'))
    new = load_spec(_write(tmp_path, 'config = ["FTFT", "TTTT"]\nband = "slow"\n'))
    assert expand(old) == expand(new)
    assert [e.config for e in expand(load_spec(_write(tmp_path, 'config = "FTFT"\n')))] == ["FTFT", "FTFT"]


def test_custom_bands_are_defined_in_the_spec(tmp_path: Path) -> None:
    body = 'config = "FTFT"\nband = ["slow", "crawl"]\n\n[bands.crawl]\nspeed_mps = [1, 3]\nego_cruise_mps = 5\n'
    spec = load_spec(_write(tmp_path, body))
    slow, crawl = (e.band for e in expand(spec))
    assert slow.name == "slow"
    assert (crawl.name, crawl.speed_mps, crawl.ego_cruise_mps) == ("crawl", (1.0, 3.0), 5.0)
    assert [_labels(e)["episode_id"] for e in expand(spec)] == ["FTFT-slow-r00", "FTFT-crawl-r00"]
    # With no band key, every band runs, the built-in ones first.
    every = load_spec(_write(tmp_path, 'config = "FTFT"\n\n[bands.crawl]\nspeed_mps = [1, 3]\nego_cruise_mps = 5\n'))
    assert [b.name for b in every.values("band")] == ["slow", "fast", "crawl"]


def test_the_campaign_record_holds_the_template_and_the_sweep(tmp_path: Path) -> None:
    record = spec_record(load_spec(_write(tmp_path, SWEEP)))
    assert json.loads(json.dumps(record)) == record
    assert record["sweep"]["gamma"] == [0.5, 0.9]
    assert record["sweep"]["band"] == [{"name": "fast", "speed_mps": [5.0, 10.0], "ego_cruise_mps": 13.0}]
    assert (record["duration_s"], record["kind"], record["perception"], record["episodes"]) == (
        8.0,
        "paper",
        "sensors",
        16,
    )
    assert "gamma" not in record  # swept: only under "sweep"
    assert record["seed"] == 5


@pytest.mark.parametrize("path", sorted(CAMPAIGNS_DIR.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_spec_loads_and_expands(path: Path) -> None:
    spec = load_spec(path)
    episodes = expand(spec)
    assert len(episodes) == spec.n_episodes
    assert len({_labels(e)["episode_id"] for e in episodes}) == len(episodes)
