"""Whole episodes with the real SUMO, MuJoCo and ProbLog, ground-truth perception."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from conftest import RunTwice

from ego_sim.cli import main
from ego_sim.episode import run_episode
from ego_sim.paths import DEFAULT_RULES
from ego_sim.record import classify_crash
from ego_sim.spec import EpisodeSpec
from ego_sim.types import Contact, EgoPose

pytestmark = pytest.mark.slow

# A representative subset of Table 1: each action, each region occupied at least once, both bands.
SUBSET = [
    ("TTTT", "slow", "steady_motion"),
    ("FTFT", "slow", "overtaking"),
    ("FTTF", "slow", "keep_distance"),
    ("FFFF", "fast", "keep_distance"),
    ("FTTT", "fast", "overtaking"),
    ("TFTF", "fast", "steady_motion"),
]


def _spec(config: str, band: str, seed: int = 3, **kw: object) -> EpisodeSpec:
    return EpisodeSpec(config=config, band=band, seed=seed, perception="ground_truth", rules=DEFAULT_RULES, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(("config", "band", "ideal"), SUBSET)
def test_ground_truth_chooses_table_1_and_never_crashes(config: str, band: str, ideal: str) -> None:
    r = run_episode(_spec(config, band))
    assert r.ideal_action == ideal
    assert r.chosen_action == ideal
    assert r.correct
    assert r.crash is None, (r.crash, r.crash_time_s, r.timeline)
    assert r.end_reason == "duration"
    assert r.sim_time_s == pytest.approx(20.0)
    # The ego moved forward along the road the whole time.
    assert r.distance_m > 20.0 * 3.0


def test_overtaking_is_carried_out_and_ends_in_the_right_lane(tmp_path: Path) -> None:
    trace = tmp_path / "trace.csv"
    r = run_episode(_spec("FTFT", "slow", trace_path=trace))
    assert r.overtakes_started == 1
    assert r.overtakes_completed == 1
    rows = trace.read_text().splitlines()
    header = rows[0].split(",")
    last = dict(zip(header, rows[-1].split(","), strict=True))
    lanes = {dict(zip(header, row.split(","), strict=True))["lane"] for row in rows[1:]}
    assert lanes == {"0", "1"}  # it went to the left lane ...
    assert last["lane"] == "0"  # ... and came back
    assert abs(float(last["y_m"]) - (-4.8)) < 0.3


def test_keep_distance_follows_without_touching(tmp_path: Path) -> None:
    trace = tmp_path / "trace.csv"
    r = run_episode(_spec("FFFF", "slow", trace_path=trace))
    assert r.crash is None
    rows = trace.read_text().splitlines()
    header = rows[0].split(",")
    gaps = [float(g) for g in (dict(zip(header, x.split(","), strict=True))["gap_ahead_m"] for x in rows[1:]) if g]
    assert min(gaps) > 2.0
    # After settling, the gap is near the time-gap law's desired gap (4 m + 1 s x speed).
    assert 3.0 < gaps[-1] < 15.0


def test_same_seed_same_everything(run_twice: RunTwice) -> None:
    outs, traces = run_twice(
        ["--config", "FTFT", "--band", "fast", "--seed", "11", "--perception", "ground_truth", "--duration", "8"]
    )
    assert outs[0] == outs[1]
    assert traces[0] == traces[1]
    assert set(outs[0]) >= {"config", "band", "seed", "ideal_action", "chosen_action", "correct", "crash",
                            "crash_time_s", "sim_time_s", "distance_m"}  # fmt: skip


def test_different_seeds_differ() -> None:
    a, b = (
        run_episode(_spec("FFFF", "fast", seed=1, duration_s=4.0)),
        run_episode(_spec("FFFF", "fast", seed=2, duration_s=4.0)),
    )
    assert a.distance_m != b.distance_m


def test_sumo_output_writes_replay(tmp_path: Path) -> None:
    out = tmp_path / "sumo"
    r = run_episode(_spec("FTTT", "slow", duration_s=3.0, sumo_output_dir=out))
    assert r.end_reason == "duration"
    names = {p.name for p in out.iterdir()}
    assert {"fcd.xml", "collisions.xml"} <= names
    assert any(n.endswith(".sumocfg") for n in names)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--config", "FTXT"], "unknown scenario 'FTXT'"),
        (["--config", "FTFT", "--band", "medium"], "unknown speed band 'medium'"),
        (["--config", "FTFT", "--duration", "0"], "--duration: must be > 0"),
        (["--config", "FTFT", "--rules", "no/such/rules.pl"], "rules file 'no/such/rules.pl' not found"),
    ],
)
def test_bad_run_input_is_one_line_exit_2(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_crash_classification() -> None:
    pose = EgoPose(100.0, 0.0, 0.0, 5.0, 0.0, 4.5, 1.8)
    assert classify_crash(pose, Contact("a", 102.25, 0.1, 0.01), None) == "rear"
    assert classify_crash(pose, Contact("a", 97.75, -0.1, 0.01), None) == "rear_struck"
    assert classify_crash(pose, Contact("a", 100.5, 0.9, 0.01), None) == "side"
    # Heading matters: the same contact point seen from an ego facing -x is at its back.
    flipped = EgoPose(100.0, 0.0, math.pi, 5.0, 0.0, 4.5, 1.8)
    assert classify_crash(flipped, Contact("a", 102.25, 0.1, 0.01), None) == "rear_struck"


def test_a_policy_that_never_brakes_rear_ends_the_car_ahead_and_it_is_called_rear(tmp_path: Path) -> None:
    # The paper's model with steady motion made worth +100: it drives on into the slower car ahead
    # (FFFF, the car ahead 1 m off the ego's line at most). The MuJoCo contact point lands on the ego's
    # front corner; the footprints say rear-end.
    rules = tmp_path / "always_steady.pl"
    rules.write_text(DEFAULT_RULES.read_text() + "\nutility(steady_motion, 100).\n")
    r = run_episode(EpisodeSpec(config="FFFF", band="fast", seed=5, perception="ground_truth", rules=rules))
    assert r.chosen_action == "steady_motion"
    assert r.end_reason == "crash"
    assert r.crash == "rear", (r.crash, r.crash_other, r.crash_time_s)


@pytest.mark.parametrize(("config", "band"), [("FTTT", "fast"), ("FFFF", "slow"), ("TTTT", "slow")])
def test_until_manoeuvre_done_ends_once_the_manoeuvre_is_over_and_the_ego_steady(config: str, band: str) -> None:
    r = run_episode(_spec(config, band, seed=7, until="manoeuvre_done", duration_s=60.0))
    assert r.end_reason == "manoeuvre_done"
    assert r.sim_time_s < 60.0
    if r.chosen_action == "overtaking":
        assert r.overtakes_completed == 1  # back in the right lane before it ended
        assert r.end_lane == 0
    # It ended 3 s (record.STEADY_END_S) after the last behavior change at the earliest (to a step).
    assert r.sim_time_s >= r.timeline[-1][0] + 3.0 - 0.05 - 1e-6


def test_until_manoeuvre_done_is_capped_by_the_duration() -> None:
    r = run_episode(_spec("FTTT", "fast", seed=7, until="manoeuvre_done", duration_s=8.0))
    assert (r.end_reason, r.sim_time_s) == ("duration", pytest.approx(8.0))


def test_no_lane_change_starts_beside_a_car_on_the_w_sw_border(tmp_path: Path) -> None:
    # A paper seed (FTTF slow, repetition 1 of campaigns/paper.toml) whose W car, slower than the ego, has
    # dropped back to the W/SW border, 6.0 m behind centre to centre (1.5 m bumper to bumper), when the policy
    # first says overtake at 4.15 s: the ego used to start the lane change right there. Now it waits (prepare)
    # until the car is 8 m behind, then changes lanes once, without aborting.
    import xml.etree.ElementTree as ET

    trace = tmp_path / "t.csv"
    r = run_episode(_spec("FTTF", "slow", seed=921911449, trace_path=trace, sumo_output_dir=tmp_path / "sumo"))
    rows = trace.read_text().splitlines()
    header = rows[0].split(",")
    phases = [dict(zip(header, row.split(","), strict=True)) for row in rows[1:]]
    start = next(p for p in phases if p["phase"] == "change_left")
    assert next(p for p in phases if p["phase"] != "lane_follow")["phase"] == "prepare"
    assert float(start["time_s"]) > 4.5
    assert (r.overtakes_started, r.overtakes_aborted) == (1, 0)
    # Where the left-lane car was, in SUMO's own output, at the step the change started (front bumpers; both
    # cars are 4.5 m long).
    t_fcd = f"{float(start['time_s']) - 0.05:.2f}"
    step = next(s for s in ET.parse(tmp_path / "sumo" / "fcd.xml").getroot() if f"{float(s.get('time')):.2f}" == t_fcd)
    x = {v.get("id"): float(v.get("x")) for v in step}  # type: ignore[arg-type]
    assert x["ego"] - x["car_W"] > 8.0
