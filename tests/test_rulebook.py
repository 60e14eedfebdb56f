"""The rulebook: one rules file per lane, each with its vocabulary, deciding from the tracks."""

from __future__ import annotations

from pathlib import Path

import pytest

from ego_sim import rulebook
from ego_sim.control.behavior import Driver, DriverConfig
from ego_sim.errors import UserError
from ego_sim.paths import DEFAULT_RULES, RULES_DIR
from ego_sim.regions import RegionGeometry, occupancy
from ego_sim.types import Surroundings, Track

W = 3.2
PAIR = {0: RULES_DIR / "lanes_2.pl", 1: RULES_DIR / "lanes_2_left.pl"}


def _around(tracks: list[Track], lane: int, n_lanes: int = 2) -> Surroundings:
    import numpy as np

    xy = np.array([[t.x_m, t.y_m] for t in tracks]).reshape(-1, 2)
    occ = occupancy(xy, W, RegionGeometry(), left_lane_exists=lane < n_lanes - 1, right_lane_exists=lane > 0)
    return Surroundings(occ, tracks, 13.0, lane, 0.0, W)


def test_parse_rules() -> None:
    assert rulebook.parse_rules("rules/driving.pl") == {None: Path("rules/driving.pl")}
    assert rulebook.parse_rules("0=a.pl, 1=b.pl") == {0: Path("a.pl"), 1: Path("b.pl")}
    assert rulebook.rules_text({0: Path("a.pl"), 1: Path("b.pl")}) == "0=a.pl,1=b.pl"
    for bad in ("", "0=a.pl,0=b.pl", "x=a.pl", "0=", "0=a.pl,b.pl"):
        with pytest.raises(UserError):
            rulebook.parse_rules(bad)


def test_lanes_must_match_the_road() -> None:
    with pytest.raises(UserError, match="no rules file for lane 1"):
        rulebook.load({0: PAIR[0]}, 2)
    with pytest.raises(UserError, match="lane 2 does not exist on a 2-lane road"):
        rulebook.load({**PAIR, 2: PAIR[1]}, 2)
    with pytest.raises(UserError, match="several rules files"):
        rulebook.load(PAIR, 2, vocabulary=RULES_DIR / "lanes_2.toml")
    with pytest.raises(UserError, match="change_lane"):  # change_lane is for two-lane roads only
        rulebook.load({None: PAIR[0]}, 3)


def test_a_foreign_model_without_a_vocabulary_is_refused_before_driving(tmp_path: Path) -> None:
    other = tmp_path / "other.pl"
    other.write_text((RULES_DIR / "lanes_2.pl").read_text())
    with pytest.raises(UserError, match="state fluent free_NE has no meaning in the built-in paper vocabulary"):
        rulebook.load({None: other}, 2)
    book = rulebook.load({None: other}, 2, vocabulary=RULES_DIR / "lanes_2.toml")
    assert book.model(0).vocabulary.source == RULES_DIR / "lanes_2.toml"


def test_the_paper_model_decides_as_the_paper_regions_say() -> None:
    book = rulebook.load({None: DEFAULT_RULES}, 2)
    leader = Track(1, 18.0, 0.0, -5.0, 0.0, 2.0)
    s = _around([leader], lane=0)
    assert book.state(s.tracks, 0, 0.0, W) == s.occupancy.fluents()
    assert book.decide(s) == ("overtaking", "overtaking")


def test_the_lane_model_switches_after_a_lane_change() -> None:
    """Right lane: a car ahead, left lane clear -> change_lane (lanes_2.pl). Then, in the left
    lane, the car now behind on the right is too close -> cruise (lanes_2_left.pl); once it is
    far behind -> change_lane back."""
    book = rulebook.load(PAIR, 2)
    assert book.model(0).rules == PAIR[0]
    assert book.model(1).rules == PAIR[1]
    driver = Driver(book.decide, DriverConfig(cruise_mps=13.0), n_lanes=2)
    slow = Track(1, 18.0, 0.0, -5.0, 0.0, 2.0)
    assert driver.decide(_around([slow], lane=0)) == "change_lane"
    assert (driver.phase, driver.target_lane) == ("change_left", 1)
    beside = Track(1, -2.0, -W, -5.0, 0.0, 4.0)  # the passed car, seen from the left lane
    driver.step(_around([beside], lane=1), 0.05)
    assert (driver.phase, driver.target_lane) == ("lane_follow", 1)
    assert book.state([beside], 1, 0.0, W) == {
        "free_NW": True,
        "free_NE": True,
        "free_SE": True,
        "free_E": False,
        "left_lane": True,
    }
    assert driver.decide(_around([beside], lane=1)) == "cruise"
    behind = Track(1, -40.0, -W, -5.0, 0.0, 8.0)
    assert driver.decide(_around([behind], lane=1)) == "change_lane"
    assert (driver.phase, driver.target_lane) == ("change_right", 0)
    assert driver.counters.decisions == 3
