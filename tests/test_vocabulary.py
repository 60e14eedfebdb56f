"""The vocabulary: its TOML format, the built-in paper vocabulary, every refusal, and fluent evaluation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ego_sim import vocabulary as voc
from ego_sim.errors import UserError
from ego_sim.paths import DEFAULT_RULES, RULES_DIR
from ego_sim.regions import RegionGeometry, occupancy

W = 3.2
PAPER_FLUENTS = ("free_N", "free_NW", "free_SW", "free_W")
PAPER_ACTIONS = ("keep_distance", "overtaking", "steady_motion")

RULES = """\
% a lane-named model
state_fluent(free_NE).
state_fluent(right_lane).
action(cruise).
action(change_lane).
0.9::free_NE(1) :- free_NE(0).
0.9::right_lane(1) :- right_lane(0), cruise.
utility(free_NE(1), 1).
"""

VOCAB = """\
[fluents.free_NE]
lane = "ego"
from_m = 0.0
to_m = 30.0
holds = "free"

[fluents.right_lane]
holds = "in_lane"
lane_index = 0

[actions]
cruise = "steady_motion"
change_lane = "change_lane"
"""


def _files(tmp_path: Path, vocab: str = VOCAB, rules: str = RULES) -> tuple[Path, Path]:
    (tmp_path / "model.pl").write_text(rules)
    (tmp_path / "model.toml").write_text(vocab)
    return tmp_path / "model.pl", tmp_path / "model.toml"


def _refused(tmp_path: Path, vocab: str, rules: str = RULES, n_lanes: int = 2) -> UserError:
    rules_path, vocab_path = _files(tmp_path, vocab, rules)
    fluents = [line[len("state_fluent(") : -2] for line in rules.splitlines() if line.startswith("state_fluent(")]
    actions = [line[len("action(") : -2] for line in rules.splitlines() if line.startswith("action(")]

    def check() -> None:
        v = voc.load(vocab_path)
        voc.check_rules(v, rules_path, fluents, actions)
        voc.check_road(v, n_lanes)

    with pytest.raises(UserError) as info:
        check()
    assert "\n" not in info.value.one_line()
    assert info.value.hint, info.value.one_line()
    return info.value


# --- the format and the paper vocabulary ---------------------------------------


def test_driving_toml_is_the_built_in_paper_vocabulary() -> None:
    written = voc.load(RULES_DIR / "driving.toml")
    assert written.fluents == voc.PAPER.fluents
    assert written.actions == voc.PAPER.actions
    assert [f.name for f in voc.PAPER.fluents] == list(PAPER_FLUENTS)
    assert voc.for_rules(DEFAULT_RULES) == written


def test_round_trip_through_toml(tmp_path: Path) -> None:
    _, path = _files(tmp_path)
    v = voc.load(path)
    assert v.fluents == (voc.RegionFluent("free_NE", "ego", 0.0, 30.0, "free"), voc.LaneFluent("right_lane", 0))
    assert v.manoeuvre("change_lane") == "change_lane"
    again = voc.parse(voc.to_toml(v), path)
    assert again == v
    slower = voc.RegionFluent("slow_N", "ego", 0.0, 40.0, "slower", by_mps=1.5)
    closing = voc.RegionFluent("fast_SW", "left", -40.0, -6.0, "closing", ttc_s=3.0)
    both = voc.Vocabulary((slower, closing), (("go", "steady_motion"),), source=path)
    assert voc.parse(voc.to_toml(both), path) == both


def test_lookup_beside_override_and_built_in(tmp_path: Path) -> None:
    rules, beside = _files(tmp_path)
    assert voc.path_for(rules) == beside
    other = tmp_path / "other.toml"
    other.write_text(VOCAB)
    assert voc.path_for(rules, other) == other
    lone = tmp_path / "lone.pl"
    lone.write_text(RULES)
    assert voc.path_for(lone) is None
    assert voc.for_rules(lone) is voc.PAPER
    assert voc.for_rules(rules).source == beside


def test_a_good_vocabulary_passes_the_checks(tmp_path: Path) -> None:
    rules, path = _files(tmp_path)
    v = voc.load(path)
    voc.check_rules(v, rules, ["free_NE", "right_lane"], ["cruise", "change_lane"])
    voc.check_road(v, 2)
    voc.check_rules(voc.PAPER, DEFAULT_RULES, PAPER_FLUENTS, PAPER_ACTIONS)
    voc.check_road(voc.PAPER, 3)


# --- refusals: one line naming the file(:line), the fluent or action, and what to do ---


def test_a_rules_fluent_the_vocabulary_does_not_define(tmp_path: Path) -> None:
    rules = RULES.replace("state_fluent(right_lane).", "state_fluent(right_lane).\nstate_fluent(free_W).")
    err = _refused(tmp_path, VOCAB, rules)
    assert err.where == f"{tmp_path / 'model.pl'}:4"
    assert "free_W" in err.message
    assert "[fluents.free_W]" in (err.hint or "")


def test_a_rules_action_the_vocabulary_does_not_map(tmp_path: Path) -> None:
    err = _refused(tmp_path, VOCAB.replace('change_lane = "change_lane"\n', ""))
    assert err.where == f"{tmp_path / 'model.pl'}:5"
    assert "change_lane" in err.message
    assert "[actions]" in (err.hint or "")


def test_the_paper_vocabulary_names_a_foreign_model(tmp_path: Path) -> None:
    """The issue's symptom: a lane-named model with no vocabulary gets a clear refusal, not a ValueError."""
    (tmp_path / "other.pl").write_text(RULES)
    with pytest.raises(UserError) as info:
        voc.check_rules(voc.for_rules(tmp_path / "other.pl"), tmp_path / "other.pl", ["free_NE"], ["cruise"])
    assert info.value.where == f"{tmp_path / 'other.pl'}:2"
    assert "built-in paper vocabulary" in info.value.message
    assert str(tmp_path / "other.toml") in (info.value.hint or "")


@pytest.mark.parametrize(
    ("old", "new", "line", "words"),
    [
        ('lane = "ego"', 'lane = "middle"', 2, ["free_NE", "unknown lane 'middle'"]),
        ('holds = "free"', 'holds = "empty"', 5, ["free_NE", "unknown holds 'empty'"]),
        ('cruise = "steady_motion"', 'cruise = "cruising"', 12, ["cruise", "unknown manoeuvre 'cruising'"]),
        ("to_m = 30.0", "to_m = -5.0", 3, ["free_NE", "from_m = 0 is not before to_m = -5"]),
        ("to_m = 30.0", "to_m = 0.0", 3, ["free_NE", "not before"]),
        ('holds = "free"', 'holds = "slower"', 5, ["free_NE", "needs by_mps"]),
        ('holds = "free"', 'holds = "closing"', 5, ["free_NE", "needs ttc_s"]),
        ('holds = "free"', 'holds = "free"\nby_mps = 2.0', 6, ["free_NE", "by_mps is only for"]),
        ("to_m = 30.0", "to_m = 30.0\nwidth_m = 3.0", 5, ["free_NE", "unknown key 'width_m'"]),
        ("[fluents.right_lane]", "[fluents.rihgt_lane]", 7, ["rihgt_lane", "does not declare"]),
        ("[actions]", "[actions]\ncurise = 'steady_motion'", 12, ["curise", "does not declare"]),
        ("lane_index = 0", "lane_index = -1", 9, ["right_lane", "lane_index"]),
        ("lane_index = 0", "lane_index = 2", 9, ["right_lane", "does not exist on a 2-lane road"]),
    ],
)
def test_refusals_name_the_line(tmp_path: Path, old: str, new: str, line: int, words: list[str]) -> None:
    if "rihgt_lane" in new:  # the typo leaves the rules file's own fluent undefined: fix the rules side too
        rules = RULES.replace("right_lane", "rihgt_lane", 1).replace("rihgt_lane", "right_lane", 1)
        text = VOCAB.replace(old, new) + '\n[fluents.right_lane]\nholds = "in_lane"\nlane_index = 0\n'
        err = _refused(tmp_path, text, rules)
    else:
        err = _refused(tmp_path, VOCAB.replace(old, new, 1))
    assert err.where == f"{tmp_path / 'model.toml'}:{line}", err.one_line()
    for word in words:
        assert word in err.one_line()


def test_change_lane_is_refused_on_a_three_lane_road(tmp_path: Path) -> None:
    err = _refused(tmp_path, VOCAB, n_lanes=3)
    assert err.where == f"{tmp_path / 'model.toml'}:13"
    assert "change_lane" in err.message
    assert "3" in err.message
    assert "change_left" in (err.hint or "")


def test_bad_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not valid TOML"):
        voc.parse("[fluents.x\n", tmp_path / "x.toml")
    with pytest.raises(UserError, match="cannot read"):
        voc.load(tmp_path / "nowhere.toml")
    with pytest.raises(UserError, match="unknown table 'fluent'"):
        voc.parse("[fluent.x]\nholds = 'free'\n", tmp_path / "x.toml")


# --- evaluation on hand-built tracks -----------------------------------------


def _eval(f: voc.RegionFluent, cars: list[tuple[float, float, float]], ego_lane: int = 0, n_lanes: int = 3) -> bool:
    a = np.array(cars, dtype=float).reshape(-1, 3)
    return voc.region_holds(f, a[:, 0], a[:, 1], a[:, 2], ego_lane=ego_lane, n_lanes=n_lanes, lane_width_m=W)


AHEAD = voc.RegionFluent("free_N", "ego", 0.0, 30.0, "free")


def test_free_and_occupied() -> None:
    occupied = voc.RegionFluent("car_N", "ego", 0.0, 30.0, "occupied")
    assert _eval(AHEAD, [])
    assert not _eval(occupied, [])
    car = [(18.0, 0.4, -2.0)]
    assert not _eval(AHEAD, car)
    assert _eval(occupied, car)
    # Outside the region: too far, behind, in the next lane.
    for x, y in [(30.5, 0.0), (-1.0, 0.0), (18.0, W)]:
        assert _eval(AHEAD, [(x, y, 0.0)])
        assert not _eval(occupied, [(x, y, 0.0)])
    # The boundaries are inclusive along the road, by the car's centre.
    assert not _eval(AHEAD, [(30.0, 0.0, 0.0)])


def test_lanes_relative_to_the_ego() -> None:
    for lane, y in [("left", W), ("left2", 2 * W), ("right", -W), ("right2", -2 * W)]:
        f = voc.RegionFluent("x", lane, -6.0, 6.0, "free")
        assert not _eval(f, [(0.0, y + 0.3, 0.0)], ego_lane=2 if "right" in lane else 0, n_lanes=5)
        assert _eval(f, [(0.0, -y, 0.0)], ego_lane=2, n_lanes=5)
    np.testing.assert_array_equal(
        voc.lane_offset_of([0.0, 1.59, 1.6, 4.79, 4.8, -1.6, -1.61, -4.8, -4.81], W), [0, 0, 1, 1, 2, -1, -1, -2, -2]
    )


def test_slower() -> None:
    slower = voc.RegionFluent("slow_N", "ego", 0.0, 40.0, "slower", by_mps=1.0)
    assert not _eval(slower, [])
    assert _eval(slower, [(20.0, 0.0, -1.5)])
    assert _eval(slower, [(20.0, 0.0, -1.0)])  # by at least by_mps
    assert not _eval(slower, [(20.0, 0.0, -0.5)])
    assert not _eval(slower, [(20.0, 0.0, 2.0)])
    assert not _eval(slower, [(45.0, 0.0, -5.0)])  # slower, but outside
    assert _eval(slower, [(45.0, 0.0, -5.0), (10.0, 0.0, -3.0)])


def test_closing() -> None:
    ahead = voc.RegionFluent("close_N", "ego", 0.0, 60.0, "closing", ttc_s=4.0)
    # 24.5 m between centres = 20 m bumper to bumper; 5 m/s slower reaches us in 4 s.
    assert _eval(ahead, [(24.5, 0.0, -5.0)])
    assert not _eval(ahead, [(24.6, 0.0, -5.0)])
    assert not _eval(ahead, [(10.0, 0.0, 1.0)])  # pulling away
    assert not _eval(ahead, [(10.0, 0.0, 0.0)])  # same speed: never
    behind = voc.RegionFluent("close_SW", "left", -60.0, -6.0, "closing", ttc_s=3.0)
    # 34.5 m behind in the left lane = 30 m gap; 10 m/s faster: 3 s.
    assert _eval(behind, [(-34.5, W, 10.0)])
    assert not _eval(behind, [(-34.5, W, 9.0)])
    assert not _eval(behind, [(-34.5, W, -10.0)])  # falling back
    np.testing.assert_array_equal(voc.closing_within([3.0, -2.0], [-0.1, 0.1], 0.5), [True, True])


def test_a_region_beyond_the_road_edge_holds_no_car() -> None:
    """Regions of a lane that does not exist are free, whatever is reported there (a ghost, a car off the road)."""
    ghost = [(0.0, W, -1.0), (12.0, -W, -5.0)]
    for holds, extra, expect in [
        ("free", {}, True),
        ("occupied", {}, False),
        ("slower", {"by_mps": 0.0}, False),
        ("closing", {"ttc_s": 10.0}, False),
    ]:
        left = voc.RegionFluent("l", "left", -30.0, 30.0, holds, **extra)
        right = voc.RegionFluent("r", "right", -30.0, 30.0, holds, **extra)
        assert _eval(left, ghost, ego_lane=2, n_lanes=3) is expect
        assert _eval(right, ghost, ego_lane=0, n_lanes=3) is expect
        assert _eval(left, ghost, ego_lane=1, n_lanes=3) is not expect
    two_left = voc.RegionFluent("ll", "left2", -30.0, 30.0, "free")
    assert _eval(two_left, [(0.0, 2 * W, 0.0)], ego_lane=1, n_lanes=3)  # lane 3 does not exist
    assert not _eval(two_left, [(0.0, 2 * W, 0.0)], ego_lane=0, n_lanes=3)


def test_in_lane_and_evaluate_in_order(tmp_path: Path) -> None:
    _, path = _files(tmp_path)
    v = voc.load(path)
    x, y, vx = np.array([10.0]), np.array([0.0]), np.array([0.0])
    assert voc.evaluate(v, x, y, vx, ego_lane=0, n_lanes=2, lane_width_m=W) == {"free_NE": False, "right_lane": True}
    out = voc.evaluate(v, x, y, vx, ego_lane=1, n_lanes=2, lane_width_m=W)
    assert list(out) == ["free_NE", "right_lane"]
    assert out == {"free_NE": False, "right_lane": False}


@pytest.mark.parametrize("ego_lane", [0, 1])
def test_the_paper_vocabulary_reproduces_todays_regions(ego_lane: int) -> None:
    """On random cars around the ego, the paper vocabulary gives ego_sim.regions' occupancy exactly."""
    rng = np.random.default_rng(ego_lane)
    for _ in range(400):
        n = int(rng.integers(0, 5))
        xy = np.column_stack([rng.uniform(-40, 40, n), rng.uniform(-2.5 * W, 2.5 * W, n)])
        truth = occupancy(
            xy, W, RegionGeometry(), left_lane_exists=ego_lane < 1, right_lane_exists=ego_lane > 0
        ).fluents()
        got = voc.evaluate(voc.PAPER, xy[:, 0], xy[:, 1], np.zeros(n), ego_lane=ego_lane, n_lanes=2, lane_width_m=W)
        assert got == truth


def test_policy_command_reads_the_vocabulary(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from ego_sim.cli import main as cli_main

    assert cli_main(["policy", str(RULES_DIR / "lanes_2.pl"), "--format", "csv"]) == 0
    assert capsys.readouterr().err == ""  # lanes_2.toml beside it defines every word
    assert cli_main(["policy", str(RULES_DIR / "lanes_2.pl"), "--vocabulary", str(RULES_DIR / "driving.toml")]) == 0
    err = capsys.readouterr().err
    assert err.startswith("ego-sim policy: warning: ")
    assert "cruise" in err
    bad = tmp_path / "bad.toml"
    bad.write_text('[fluents.free_NE]\nlane = "up"\nholds = "free"\nfrom_m = 0\nto_m = 1\n')
    assert cli_main(["policy", str(RULES_DIR / "lanes_2.pl"), "--vocabulary", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"{bad}:2: fluent free_NE: unknown lane 'up'" in err


def test_evaluate_cars_gives_the_array_functions_truth_values() -> None:
    """``evaluate_cars`` works car by car in Python floats; on every vocabulary of the project and every
    kind of region, on boundary, random and non-finite cars, its values are :func:`region_holds`'s."""
    kinds = [
        voc.RegionFluent("a", "ego", 0.0, 30.0, "free"),
        voc.RegionFluent("b", "left", -6.0, 6.0, "occupied"),
        voc.RegionFluent("c", "right", 0.0, 40.0, "slower", by_mps=1.0),
        voc.RegionFluent("d", "left2", -60.0, -6.0, "closing", ttc_s=3.0),
        voc.RegionFluent("e", "ego", 0.0, 60.0, "closing", ttc_s=4.0),
    ]
    vocabularies = [voc.for_rules(p) for p in sorted(RULES_DIR.glob("*.pl"))]
    vocabularies.append(voc.Vocabulary(fluents=tuple(kinds), actions=voc.PAPER.actions))
    rng = np.random.default_rng(7)
    edges_x = [0.0, -0.0, 6.0, -6.0, 30.0, 40.0, -60.0, 24.5, -34.5, 4.5, -4.5, 60.0]
    edges_y = [0.0, -0.0, W / 2, -W / 2, 1.5 * W, -1.5 * W, 2.5 * W, W, -W, 2 * W]
    edges_v = [0.0, -0.0, -1.0, -5.0, 10.0, 1.0, -10.0, np.nan, np.inf]
    for trial in range(400):
        n = int(rng.integers(0, 5))
        if trial % 2:
            cars = np.column_stack([rng.choice(edges_x, n), rng.choice(edges_y, n), rng.choice(edges_v, n)])
        else:
            cars = np.column_stack([rng.uniform(-70, 70, n), rng.uniform(-3 * W, 3 * W, n), rng.uniform(-12, 12, n)])
        for vocabulary in vocabularies:
            for ego_lane, n_lanes in [(0, 2), (1, 2), (1, 3), (2, 5)]:
                got = voc.evaluate_cars(
                    vocabulary, [tuple(c) for c in cars.tolist()], ego_lane=ego_lane, n_lanes=n_lanes, lane_width_m=W
                )
                for f in vocabulary.fluents:
                    if isinstance(f, voc.RegionFluent):
                        want = voc.region_holds(
                            f, cars[:, 0], cars[:, 1], cars[:, 2], ego_lane=ego_lane, n_lanes=n_lanes, lane_width_m=W
                        )
                        assert got[f.name] == want, (f, cars, ego_lane, n_lanes)
                    else:
                        assert got[f.name] == (ego_lane == f.lane_index), (f, ego_lane)
