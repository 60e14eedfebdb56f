"""The shipped models driven in real episodes (SUMO + MuJoCo): any lane, both roads, scenarios from a state."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ego_sim.campaign.spec import expand, load_spec
from ego_sim.cli import main as cli_main
from ego_sim.episode import run_episode
from ego_sim.paths import CAMPAIGNS_DIR, RULES_DIR
from ego_sim.spec import EpisodeSpec

THREE = RULES_DIR / "three_lane.pl"
PAIR = ((0, RULES_DIR / "lanes_2.pl"), (1, RULES_DIR / "lanes_2_left.pl"))
ALL_FREE = {"free_N": True, "free_NW": True, "free_SW": True, "free_W": True, "free_NE": True, "free_E": True}
ALL_FREE |= {"free_SE": True, "slower_N": False}


def _three(state: dict[str, bool], lane: int, **kw: object) -> EpisodeSpec:
    defaults: dict[str, object] = {"perception": "ground_truth", "band": "fast", "seed": 3}
    return EpisodeSpec(
        kind="state",
        rules=THREE,
        lanes=3,
        lane=lane,
        state=tuple(state.items()),
        **(defaults | kw),  # type: ignore[arg-type]
    )


def _fails(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert cli_main(["run", *argv]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("ego-sim run: ")
    return lines[0]


@pytest.mark.slow
def test_a_lane_change_to_either_side_on_the_three_lane_road() -> None:
    """From the middle lane: past a slower car on the left (change_left), and back to the right when it is clear."""
    left = run_episode(_three(ALL_FREE | {"free_N": False, "slower_N": True}, 1, duration_s=7.0))
    assert (left.ideal_action, left.chosen_action, left.crash, left.end_reason) == (
        "change_left",
        "change_left",
        None,
        "duration",
    )
    assert left.end_lane == 2
    assert abs(left.end_offset_m) < 0.5
    right = run_episode(_three(ALL_FREE, 1, duration_s=7.0))
    assert (right.ideal_action, right.chosen_action, right.crash) == ("change_right", "change_right", None)
    assert right.end_lane == 0
    assert [b for _, b in right.timeline][:2] == ["steady_motion", "change_right"]


@pytest.mark.slow
def test_the_lane_rules_switch_after_a_lane_change(capsys: pytest.CaptureFixture[str]) -> None:
    """Right lane, a car ahead: lanes_2.pl changes lanes; in the left lane lanes_2_left.pl decides and
    brings the ego back once the right lane is clear behind the car it passed."""
    argv = ["--rules", "0=rules/lanes_2.pl,1=rules/lanes_2_left.pl", "--lane", "0", "--band", "slow"]
    argv += ["--state", "free_NE=F,free_NW=T,free_SW=T,free_W=T", "--perception", "ground_truth", "--json"]
    assert cli_main(["run", *argv]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["lane"], out["lanes"]) == (0, 2)
    assert out["state"] == {"free_NE": False, "free_NW": True, "free_SW": True, "free_W": True, "right_lane": True}
    assert list(out["state"]) == ["free_NE", "free_NW", "free_SW", "free_W", "right_lane"]  # the rules file's order
    assert (out["ideal_action"], out["chosen_action"], out["correct"], out["crash"]) == (
        "change_lane",
        "change_lane",
        True,
        None,
    )
    # change_left (lanes_2.pl's change_lane from lane 0), then change_right: only lanes_2_left.pl decides that.
    behaviors = [b for _, b in out["timeline"]]
    assert behaviors[:2] == ["steady_motion", "change_left"]
    assert "change_right" in behaviors[2:]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("lane", "changes"),
    [(1, {"free_N": False, "slower_N": True, "free_E": False}), (0, {"free_N": False, "slower_N": False})],
)
def test_sensors_see_the_placed_state(lane: int, changes: dict[str, bool]) -> None:
    """With camera and lidar: the lane estimate knows the lane of three, the lidar both sides."""
    state = ALL_FREE | changes
    result = run_episode(_three(state, lane, perception="sensors", duration_s=6.0, seed=11))
    assert result.chosen_action == result.ideal_action
    assert result.crash is None
    assert result.occupancy_accuracy == 1.0
    assert result.state_accuracy is not None
    assert result.state_accuracy > 0.95  # the model's own fluents, slower_N included


def test_bad_runs_are_refused_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    three = ["--rules", str(THREE), "--lanes", "3"]
    line = _fails(capsys, *three, "--lane", "1", "--state", "free_N=F,free_NW=T")
    assert "the state does not give free_SW, free_W, free_NE, free_E, free_SE, slower_N" in line
    line = _fails(capsys, *three, "--lane", "3", "--state", "free_N=F")
    assert "lane 3 does not exist on a 3-lane road" in line
    line = _fails(capsys, *three, "--config", "FTTT")
    assert "--config names the paper's regions" in line
    line = _fails(capsys, "--rules", "rules/lanes_2.pl", "--lanes", "3", "--state", "free_NE=F")
    assert "change_lane (to the other lane) needs a two-lane road, this one has 3" in line
    line = _fails(capsys, "--rules", "0=rules/lanes_2.pl", "--state", "free_NE=F")
    assert "no rules file for lane 1 of the 2-lane road" in line
    line = _fails(capsys, *three, "--lane", "0", "--state", ",".join(f"{k}=T" for k in ALL_FREE) + ",free_E=F")
    assert "free_E is given twice" in line
    other = tmp_path / "other.pl"
    other.write_text((RULES_DIR / "lanes_2.pl").read_text())
    line = _fails(capsys, "--rules", str(other), "--state", "free_NE=F")
    assert f"{other}:16: state fluent free_NE has no meaning in the built-in paper vocabulary" in line


def test_campaign_specs_of_the_shipped_models() -> None:
    three = load_spec(CAMPAIGNS_DIR / "three_lane.toml")
    episodes = expand(three)
    assert three.n_episodes == len(episodes) == (24 + 192 + 24) * 2
    assert {e.lane for e in episodes} == {0, 1, 2}
    assert all(e.kind == "state" and e.lanes == 3 and e.perception == "sensors" for e in episodes)
    ids = [dict(e.labels)["episode_id"] for e in episodes]
    assert len(set(ids)) == len(ids)
    pair = load_spec(CAMPAIGNS_DIR / "lanes_2.toml")
    assert pair.n_episodes == 16 * 2 * 2
    assert expand(pair)[0].rules == PAIR


def test_a_campaign_lists_its_states(tmp_path: Path) -> None:
    spec = tmp_path / "c.toml"
    spec.write_text(
        'name = "c"\nkind = "state"\nrules = "'
        + str(RULES_DIR / "lanes_2.pl")
        + '"\nbands = ["slow"]\nstates = [{free_NE = false, free_NW = true, free_SW = true, free_W = true},\n'
        "          {free_NE = true, free_NW = true, free_SW = true, free_W = true}]\n"
    )
    episodes = expand(load_spec(spec))
    assert [dict(e.state or ())["free_NE"] for e in episodes] == [False, True]
    assert [dict(e.labels)["episode_id"] for e in episodes] == ["FTTT-slow-r00", "TTTT-slow-r00"]


@pytest.mark.slow
def test_a_campaign_of_the_pair_reports_both_policies_and_its_states(tmp_path: Path) -> None:
    from ego_sim.campaign.executors import LocalExecutor
    from ego_sim.campaign.runner import run_campaign

    spec = tmp_path / "c.toml"
    spec.write_text(
        'name = "c"\nkind = "state"\nlane = [0, 1]\nbands = ["fast"]\nperception = "ground_truth"\n'
        "duration_s = 2.0\nstates = [{free_NE = true, free_NW = true, free_SW = true, free_W = true}]\n"
        f'[rules]\n0 = "{RULES_DIR / "lanes_2.pl"}"\n1 = "{RULES_DIR / "lanes_2_left.pl"}"\n'
    )
    outcome = run_campaign(load_spec(spec), tmp_path / "out", LocalExecutor(workers=1), progress=None)
    # The state names lanes_2.pl's fluents: it can be placed in lane 0 only (lane 1's model has free_E, ...).
    assert outcome.stats.ran == 1
    assert "slow" not in outcome.summary
    assert "fast          1       0  1 (100.0%" in outcome.summary
    policy = json.loads((tmp_path / "out" / "policy.json").read_text())
    assert [(m["rules"], m["lanes"]) for m in policy["models"]] == [(str(r), [lane]) for lane, r in PAIR]
    assert policy["models"][1]["manoeuvres"] == {
        "keep_distance": "keep_distance",
        "cruise": "steady_motion",
        "change_lane": "change_lane",
    }
    states_csv = (tmp_path / "out" / "states.csv").read_text().splitlines()
    assert states_csv[1] == '0,"free_NE=T,free_NW=T,free_SW=T,free_W=T,right_lane=T",fast,cruise,1,1,0'
    page = outcome.report.read_text()
    assert "Policy (lane 0)" in page
    assert "Policy (lane 1)" in page


def test_a_listed_state_that_fits_no_lane_is_refused(tmp_path: Path) -> None:
    from ego_sim.errors import UserError

    spec = tmp_path / "c.toml"
    spec.write_text(
        f'name = "c"\nkind = "state"\nrules = "{RULES_DIR / "lanes_2.pl"}"\n'
        "states = [{free_NE = false, free_NW = true, free_SW = true}]\n"
    )
    with pytest.raises(
        UserError, match=r"c\.toml:4: states\[0\]: can be placed in no lane: the state does not give free_W"
    ):
        load_spec(spec)


@pytest.mark.slow
def test_the_paper_overtake_from_the_middle_lane_comes_back_to_it() -> None:
    """--config on the three-lane road: the paper's regions around the middle lane, placed from the state."""
    r = run_episode(EpisodeSpec(config="FTTT", lanes=3, lane=1, band="fast", perception="ground_truth", seed=2))
    assert (r.ideal_action, r.chosen_action, r.crash) == ("overtaking", "overtaking", None)
    assert (r.overtakes_started, r.overtakes_completed) == (1, 1)
    assert r.end_lane == 1
    assert r.placed_state == "free_N=F,free_NW=T,free_SW=T,free_W=T"


@pytest.mark.slow
def test_density_traffic_on_the_three_lane_road() -> None:
    r = run_episode(
        EpisodeSpec(
            kind="density",
            config=None,
            density_veh_per_km_per_lane=15.0,
            lanes=3,
            lane=2,
            duration_s=6.0,
            perception="ground_truth",
            band="fast",
            seed=4,
        )
    )
    assert (r.end_reason, r.crash, r.end_lane) == ("duration", None, 2)
    assert r.decisions > 0
