"""Guards off, built-in comparison policies, the reference policy, and the comparison that ranks policies."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from ego_sim import cli
from ego_sim.campaign.spec import expand, load_spec
from ego_sim.control import behavior
from ego_sim.control.behavior import Driver, DriverConfig, paper_decider
from ego_sim.episode import run_episode
from ego_sim.errors import UserError
from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import Policy, solve
from ego_sim.report import compare
from ego_sim.spec import EpisodeSpec
from ego_sim.types import Occupancy, Surroundings, Track
from ego_sim.validate import check_spec

CAMPAIGNS = Path(__file__).parents[1] / "campaigns"
LANE_M, EGO_MPS = 3.2, 13.0
LEADER = Track(id=1, x_m=20.0, y_m=0.0, vx_mps=-6.0, vy_mps=0.0, age_s=2.0)
CLOSING = Track(id=2, x_m=-15.0, y_m=LANE_M, vx_mps=7.0, vy_mps=0.0, age_s=2.0)


@pytest.fixture(scope="module")
def policy() -> Policy:
    return solve(DEFAULT_RULES)


@pytest.fixture(scope="module")
def worse_rules(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's model with a rear-end crash worth -1 instead of -30: it keeps steady motion behind a car
    whenever the left lane is taken."""
    text = DEFAULT_RULES.read_text(encoding="utf-8")
    worse = text.replace("utility(rear_crash(1), -30).", "utility(rear_crash(1), -1).")
    assert worse != text
    path = tmp_path_factory.mktemp("rules") / "driving_crash_utility_1.pl"
    path.write_text(worse, encoding="utf-8")
    return path


def _around(tracks: list[Track], *, offset_m: float = 0.0, **free: bool) -> Surroundings:
    return Surroundings(Occupancy(**free), tracks, EGO_MPS, 0, offset_m, LANE_M)


@pytest.mark.parametrize("guards", [True, False])
def test_without_guards_an_overtake_starts_at_once_and_never_aborts(policy: Policy, guards: bool) -> None:
    d = Driver(paper_decider(policy.action), DriverConfig(cruise_mps=EGO_MPS), guards=guards)
    s = _around([LEADER, CLOSING], free_N=False, free_SW=False)  # FTFT: overtake, a car closing behind-left
    assert d.decide(s) == behavior.OVERTAKE
    assert d.step(s, 0.05).phase == ("prepare" if guards else "change_left")
    if guards:
        return
    beside = Track(id=3, x_m=0.5, y_m=LANE_M - 1.0, vx_mps=0.0, vy_mps=0.0, age_s=0.5)
    command = d.step(_around([LEADER, beside], offset_m=1.0, free_N=False, free_W=False), 0.05)
    assert (command.phase, command.target_lane) == ("change_left", 1)
    assert d.counters.overtakes_aborted == 0


def test_the_constant_policies_answer_one_action_and_are_named_in_the_row() -> None:
    spec = check_spec(EpisodeSpec(policy="always_keep_distance", config="TTTT", perception="ground_truth"))
    r = run_episode(spec)
    assert r.chosen_action == "keep_distance"
    assert r.ideal_action == "keep_distance"  # the policy under test's own action: it executes its policy
    assert r.as_row()["policy"] == "always_keep_distance"
    # The default episode is named after its rules file.
    assert run_episode(EpisodeSpec(config="TTTT", perception="ground_truth", duration_s=2)).as_row()["policy"] == (
        "driving"
    )


@pytest.mark.slow
def test_the_reference_scores_every_decision_on_the_true_state(worse_rules: Path) -> None:
    spec = EpisodeSpec(
        kind="scenarios", scenario="braking_leader", band="slow", seed=4, perception="ground_truth", duration_s=12,
        reference=worse_rules,
    )  # fmt: skip
    r = run_episode(spec)
    # N and NW taken: the paper keeps distance, the worse model keeps steady motion.
    assert (r.chosen_action, r.reference_action) == ("keep_distance", "steady_motion")
    assert r.reference_decisions == r.decisions > 10
    assert r.reference_agreeing < r.reference_decisions


@pytest.mark.slow
def test_the_sumo_policy_drives_the_ego_with_sumo_models() -> None:
    spec = EpisodeSpec(
        kind="scenarios", scenario="cut_in", band="fast", seed=1, perception="ground_truth", duration_s=15
    )
    r = run_episode(replace(spec, policy="sumo"))
    assert r.end_reason == "duration"
    assert r.chosen_action == ""  # SUMO has no decision to score
    assert r.distance_m > 100.0  # it drove
    assert r.overtakes_started >= 1  # LC2013 passes the slower car that cut in


@pytest.mark.slow
def test_the_comparison_ranks_a_worse_rules_file_and_always_steady_below_the_paper(worse_rules: Path) -> None:
    rows = []
    for policy in (None, str(worse_rules), "always_steady"):
        for scenario in ("braking_leader", "cut_in", "cut_out"):
            for seed in range(2):
                spec = EpisodeSpec(
                    kind="scenarios", scenario=scenario, band="fast", seed=seed, perception="ground_truth",
                    duration_s=20, guards="off", policy=policy,
                )  # fmt: skip
                row = {k: "" if v is None else str(v) for k, v in run_episode(spec).as_row().items()}
                rows.append({**row, "status": "ok"})
    order = compare.ranking(rows)
    assert order.index("driving") < order.index(worse_rules.stem)
    assert order.index("driving") < order.index("always_steady")
    table = compare.comparison(rows).set_index("policy")
    assert table.loc["driving", "crashes"] < table.loc[worse_rules.stem, "crashes"]
    assert table.loc["driving", "crashes_high"] <= 1.0


def test_the_scenarios_campaign_crosses_scenarios_bands_and_policies_on_the_same_seeds() -> None:
    spec = load_spec(CAMPAIGNS / "scenarios.toml")
    episodes = expand(spec)
    assert spec.n_episodes == 5 * 2 * 4 * 30
    by_policy: dict[str, list[tuple[str, str, int]]] = {}
    for e in episodes:
        key = (e.scenario or "", e.band.name, e.seed)
        by_policy.setdefault(str(e.policy), []).append(key)
    keys = list(by_policy.values())
    assert len(keys) == 4
    assert all(k == keys[0] for k in keys[1:])
    assert {e.perception for e in episodes} == {"sensors"}
    uniform = load_spec(CAMPAIGNS / "paper_uniform.toml")
    paper = load_spec(CAMPAIGNS / "paper.toml")
    assert [e.seed for e in expand(uniform)] == [e.seed for e in expand(paper)]
    assert {e.placement for e in expand(uniform)} == {"uniform"}


def test_run_takes_a_scenario_with_params_and_refuses_unknown_ones(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--scenario", "braking_leader", "--param", "brake_at_s=2", "--param", "decel_mps2=3:5"]
    assert cli.main(["run", *argv, "--perception", "ground_truth", "--duration", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "braking_leader"
    assert out["event_time_s"] == pytest.approx(2.0)
    assert cli.main(["run", "--scenario", "nope"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    assert cli.main(["run", "--scenario", "cut_in", "--param", "gap=1"]) == 2
    assert "has no parameter 'gap'" in capsys.readouterr().err
    assert cli.main(["run", "--scenario", "cut_in", "--param", "time_gap_s=2:1"]) == 2
    assert cli.main(["run", "--config", "FTTT", "--policy", "nope.pl"]) == 2
    assert cli.main(["run"]) == 2


def test_a_campaign_narrows_a_scenario_parameter_in_a_params_table(tmp_path: Path) -> None:
    spec_file = tmp_path / "c.toml"
    spec_file.write_text(
        'name = "c"\nkind = "scenarios"\nscenarios = ["cut_in", "braking_leader"]\n'
        'policies = ["always_steady", "sumo"]\n'
        "[params.cut_in]\ntime_gap_s = [1.0, 1.2]\n[params.braking_leader]\ndecel_mps2 = 6.0\n",
        encoding="utf-8",
    )
    episodes = expand(load_spec(spec_file))
    assert len(episodes) == 2 * 2 * 2  # bands x scenarios x policies: the parameters are not a sweep
    assert episodes[0].params == (("cut_in.time_gap_s", 1.0, 1.2), ("braking_leader.decel_mps2", 6.0, 6.0))
    spec_file.write_text('name = "c"\nkind = "scenarios"\n[params.cut_in]\ngap = 1.0\n', encoding="utf-8")
    with pytest.raises(UserError, match="scenario 'cut_in' has no parameter 'gap'"):
        load_spec(spec_file)


@pytest.mark.slow
def test_the_sumo_policy_starts_in_the_lane_the_episode_gives() -> None:
    """From the middle lane of three with nobody around, SUMO's twin and the MuJoCo car stay in that lane."""
    spec = EpisodeSpec(config="TTTT", lanes=3, lane=1, band="fast", perception="ground_truth", seed=2, duration_s=6)
    r = run_episode(replace(spec, policy="sumo"))
    assert (r.end_reason, r.crash, r.end_lane, r.overtakes_started) == ("duration", None, 1, 0)
    assert abs(r.end_offset_m) < 0.5


def test_library_scenarios_refuse_another_start_lane() -> None:
    with pytest.raises(UserError, match="lane 0"):
        check_spec(EpisodeSpec(kind="scenarios", scenario="cut_in", lanes=3, lane=1))
