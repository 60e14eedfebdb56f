"""Every decision scored: the policy's action on the perceived state against its action on the true state."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from ego_sim.control import behavior
from ego_sim.paths import DEFAULT_RULES
from ego_sim.policy import Policy, solve
from ego_sim.record import DECISION_HEADER, Recorder, decision_trace_path
from ego_sim.regions import RegionGeometry
from ego_sim.result import EpisodeResult
from ego_sim.traffic.net import ensure_net, read_road
from ego_sim.types import EgoPose, Occupancy, Surroundings, VehicleState


@pytest.fixture(scope="module")
def policy() -> Policy:
    return solve(DEFAULT_RULES)


def test_decision_agreement_and_fluent_confusion_on_a_hand_made_trace(policy: Policy, tmp_path: Path) -> None:
    road = read_road(ensure_net())
    y0 = road.lane_center_y_m[0]
    ego = EgoPose(100.0, y0, 0.0, 8.0, 0.0, 4.5, 1.8)
    # The truth throughout: a car 18 m ahead in the ego's lane, the left lane empty: FTTT, Table 1 overtakes.
    ahead = VehicleState("car_N", 118.0, y0, 0.0, 5.0, 4.5, 1.8, 0)
    result = EpisodeResult(kind="paper", seed=0, config="FTTT", band="slow", density_veh_per_km_per_lane=0.0,
                           perception="sensors", ideal_action="overtaking")  # fmt: skip
    trace = tmp_path / "t.csv"
    rec = Recorder(
        result, road, RegionGeometry(), sensors=True, trace_path=trace, start=ego, first_behavior=behavior.STEADY,
        policy=lambda s: policy.action(s.occupancy.fluents()),  # the decision scored on the true surroundings
    )  # fmt: skip

    def seen(config: str) -> Surroundings:
        free = dict(zip(("free_N", "free_NW", "free_SW", "free_W"), (c == "T" for c in config), strict=True))
        return Surroundings(Occupancy(**free), (), ego.speed_mps, 0, 0.0, road.lane_width_m)

    # perceived FTTT: right; TTTT: the car ahead missed (steady motion, disagrees); FTFT: a ghost behind-left
    # (Table 1 still overtakes: agrees although SW is wrong); FFTT: a ghost ahead-left (keep distance).
    for k, config in enumerate(("FTTT", "TTTT", "FTFT", "FFTT")):
        rec.decision(1.0 + k / 10, policy.action(seen(config).occupancy.fluents()), seen(config), ego, [ahead])
    rec.finish(2.0, ego, behavior.Counters(decisions=4), None)

    assert (result.chosen_action, result.correct) == ("overtaking", True)
    assert result.decisions == 4
    assert result.decisions_agreeing == 2
    # free_N: truly occupied at all 4; perceived free once (the dangerous false "free").
    assert (result.free_N_tp, result.free_N_fp, result.free_N_fn, result.free_N_tn) == (0, 1, 0, 3)
    assert (result.free_SW_tp, result.free_SW_fp, result.free_SW_fn, result.free_SW_tn) == (3, 0, 1, 0)
    assert (result.free_NW_tp, result.free_NW_fn) == (3, 1)
    assert (result.free_W_tp, result.free_W_fp, result.free_W_fn, result.free_W_tn) == (4, 0, 0, 0)
    # The causes of the two disagreements: N once, NW once; SW was wrong only at an agreeing decision.
    assert (result.disagreements_N, result.disagreements_NW, result.disagreements_SW, result.disagreements_W) == (
        1, 1, 0, 0,
    )  # fmt: skip

    path = decision_trace_path(trace)
    assert path == tmp_path / "t.decisions.csv"
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == DECISION_HEADER
    assert [(r["true_state"], r["perceived_state"], r["true_action"], r["action"], r["agree"], r["wrong_regions"])
            for r in rows] == [
        ("FTTT", "FTTT", "overtaking", "overtaking", "1", ""),
        ("FTTT", "TTTT", "overtaking", "steady_motion", "0", "N"),
        ("FTTT", "FTFT", "overtaking", "overtaking", "1", "SW"),
        ("FTTT", "FFTT", "overtaking", "keep_distance", "0", "NW"),
    ]  # fmt: skip


@pytest.mark.slow
def test_an_episode_scores_every_decision_and_writes_the_decision_trace(tmp_path: Path) -> None:
    from ego_sim.episode import run_episode
    from ego_sim.spec import EpisodeSpec

    trace = tmp_path / "t.csv"
    r = run_episode(EpisodeSpec(config="FTFT", band="slow", seed=7, perception="sensors", trace_path=trace))
    with decision_trace_path(trace).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == r.decisions > 1
    assert r.decisions_agreeing == sum(int(row["agree"]) for row in rows)
    for region in ("N", "NW", "SW", "W"):
        cells = [getattr(r, f"free_{region}_{c}") for c in ("tp", "fp", "fn", "tn")]
        assert sum(cells) == r.decisions
    assert rows[0]["time_s"] == "1.000"
    assert rows[0]["action"] == r.chosen_action


def test_with_ground_truth_every_decision_sees_the_true_state(tmp_path: Path) -> None:
    """Ground truth hands the recorder the cars' exact tracks it saw at the decision's step (it computes them
    only otherwise): the perceived and the true state agree at every decision, in every region."""
    from ego_sim.episode import run_episode
    from ego_sim.spec import EpisodeSpec

    trace = tmp_path / "t.csv"
    r = run_episode(EpisodeSpec(config="FTTF", band="fast", seed=3, perception="ground_truth", trace_path=trace))
    with decision_trace_path(trace).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == r.decisions > 1
    assert all(row["true_state"] == row["perceived_state"] and row["agree"] == "1" for row in rows)
    assert r.decisions_agreeing == r.decisions
    for region in ("N", "NW", "SW", "W"):
        assert getattr(r, f"free_{region}_fp") == getattr(r, f"free_{region}_fn") == 0
