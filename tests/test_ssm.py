"""SUMO's SSM device on the ego twin, against real SUMO: hand-worked TTC and DRAC, the shadow, the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from ego_sim.errors import EpisodeError
from ego_sim.traffic import ssm
from ego_sim.traffic.net import ensure_net
from ego_sim.traffic.sim import Traffic
from ego_sim.types import EgoPose

DT_S = 0.05


def pose(x_m: float, y_m: float, speed_mps: float) -> EgoPose:
    return EgoPose(x_m, y_m, 0.0, speed_mps, 0.0, 4.5, 1.8)


def approach(out: Path | None) -> Traffic:
    """The ego at 10 m/s, 25.5 m behind a car at 4 m/s; after 61 steps (gap 7.2 m) it slows to 4 m/s."""
    t = Traffic(ensure_net(), seed=3, step_length_s=DT_S, output_dir=out)
    x0, y0 = t.road.x_start_m + 50.0, t.road.lane_center_y_m[0]
    t.add_ego(pose(x0, y0, 10.0))
    t.add_car("lead", lane=0, x_m=x0 + 30.0, speed_mps=4.0)
    x, v = x0, 10.0
    for k in range(160):
        t.step()
        if k == 61:
            v = 4.0
        x += v * DT_S
        t.move_ego(pose(x, y0, v))
    t.close()
    return t


def test_ttc_and_drac_of_an_approach_are_the_hand_worked_values(tmp_path: Path) -> None:
    t = approach(tmp_path)
    s = t.ssm()
    # Closest: 7.2 m bumper to bumper closing at 6 m/s: TTC 1.2 s, DRAC 6^2 / (2 * 7.2) = 2.5 m/s^2.
    assert s.min_ttc_s == pytest.approx(1.2, abs=0.06)
    assert s.max_drac_mps2 == pytest.approx(2.5, abs=0.15)
    assert s.min_pet_s is None  # no crossing or merging zone on a straight edge
    assert s.conflicts == 1
    # The figures are SUMO's own file's: read it here independently.
    import xml.etree.ElementTree as ET

    (conflict,) = ET.parse(tmp_path / ssm.SSM_FILE).getroot().iter("conflict")
    assert (conflict.get("ego"), conflict.get("foe")) == ("ego", "lead")
    assert float(conflict.find("minTTC").get("value")) == s.min_ttc_s  # type: ignore[union-attr]
    assert float(conflict.find("maxDRAC").get("value")) == s.max_drac_mps2  # type: ignore[union-attr]


def test_without_an_output_dir_the_file_is_a_temporary_one_that_is_removed() -> None:
    t = approach(None)
    assert t.ssm().conflicts == 1
    assert not t._ssm_path.exists()


def test_the_figures_are_there_only_after_close() -> None:
    with Traffic(ensure_net(), seed=3, step_length_s=DT_S) as t, pytest.raises(EpisodeError, match="after close"):
        t.ssm()
    assert t.ssm() == ssm.summarize([])


def test_a_lane_change_sumo_sees_the_target_lane_only_once_the_twins_front_crosses(tmp_path: Path) -> None:
    # The ego crosses to the left lane in 3 s at 10 m/s behind a car at 5 m/s there, and slows to 5 m/s at 3.05 s.
    t = Traffic(ensure_net(), seed=3, step_length_s=DT_S, output_dir=tmp_path)
    road = t.road
    x0, y0, y1 = road.x_start_m + 50.0, road.lane_center_y_m[0], road.lane_center_y_m[1]
    t.add_ego(pose(x0, y0, 10.0))
    t.add_car("left", lane=1, x_m=x0 + 25.0, speed_mps=5.0)
    x, y, v = x0, y0, 10.0
    for k in range(140):
        t.step()
        if 20 <= k < 80:
            y += (y1 - y0) / 60
        if k == 60:
            v = 5.0
        x += v * DT_S
        t.move_ego(pose(x, y, v))
    t.close()
    (conflict,) = ssm.read_conflicts(tmp_path / ssm.SSM_FILE)  # the shadow is neither equipped nor a foe
    assert (conflict.ego, conflict.foe) == ("ego", "left")
    # Last step before the slow-down, 3.05 s: ego x0 + 30 m, the car x0 + 40.25 m: 5.75 m at 5 m/s (SUMO
    # reads the step before it: 1.1 s).
    assert conflict.min_ttc_s == pytest.approx(1.15, abs=0.06)
    assert t.ssm().conflicts == 1


def test_read_conflicts_keeps_the_twins_and_reads_na(tmp_path: Path) -> None:
    path = tmp_path / "ssm.xml"
    path.write_text(
        """<SSMLog>
    <conflict begin="0" end="4" ego="ego" foe="ego.shadow"><minTTC value="0.1"/></conflict>
    <conflict begin="1" end="5" ego="ego" foe="a"><minTTC value="2.0"/><maxDRAC value="NA"/><PET value="NA"/></conflict>
    <conflict begin="4.5" end="6" ego="other" foe="a"><minTTC value="0.5"/><maxDRAC value="9.5"/></conflict>
    <conflict begin="9" end="12" ego="ego" foe="a"><minTTC value="NA"/><maxDRAC value="4.0"/></conflict>
    <conflict begin="2" end="3" ego="ego" foe="b"><PET value="1.25"/></conflict>
</SSMLog>
""",
        encoding="utf-8",
    )
    conflicts = ssm.read_conflicts(path)
    assert [(c.ego, c.foe, c.begin_s) for c in conflicts] == [("ego", "a", 1.0), ("ego", "a", 9.0), ("ego", "b", 2.0)]
    assert conflicts[0].max_drac_mps2 is None
    assert conflicts[1].min_ttc_s is None
    s = ssm.summarize(conflicts)
    assert (s.min_ttc_s, s.max_drac_mps2, s.min_pet_s, s.conflicts) == (2.0, 4.0, 1.25, 3)


def test_an_unreadable_file_is_an_episode_error(tmp_path: Path) -> None:
    (tmp_path / "ssm.xml").write_text("<SSMLog><conflict", encoding="utf-8")
    with pytest.raises(EpisodeError, match="SSM output"):
        ssm.read_conflicts(tmp_path / "ssm.xml")


@pytest.mark.slow
def test_an_episodes_ssm_figures_are_those_of_sumos_file(tmp_path: Path) -> None:
    # FTTF fast (a paper seed): the ego closes in on the slower car ahead, brakes and keeps distance.
    import xml.etree.ElementTree as ET

    from ego_sim.episode import run_episode
    from ego_sim.paths import DEFAULT_RULES
    from ego_sim.spec import EpisodeSpec

    spec = EpisodeSpec(
        config="FTTF", band="fast", seed=2083387866, perception="ground_truth", rules=DEFAULT_RULES,
        sumo_output_dir=tmp_path,
    )  # fmt: skip
    r = run_episode(spec)
    assert r.end_reason == "duration"
    elements = [c for c in ET.parse(tmp_path / ssm.SSM_FILE).getroot().iter("conflict") if c.get("ego") == "ego"]
    assert elements, "SUMO logged no conflict"
    ttc = [float(v) for c in elements if (v := c.find("minTTC").get("value")) != "NA"]  # type: ignore[union-attr]
    drac = [float(v) for c in elements if (v := c.find("maxDRAC").get("value")) != "NA"]  # type: ignore[union-attr]
    assert r.min_ttc_s == pytest.approx(min(ttc), abs=1e-4)
    assert r.max_drac_mps2 == pytest.approx(max(drac), abs=1e-4)
    assert r.min_pet_s is None
    assert r.conflicts == len(elements)
    # Our footprint TTC sees the same approach to the same car in the ego's lane: within a step's change.
    assert r.min_ttc_footprint_s == pytest.approx(r.min_ttc_s, abs=0.1)
    # Our own braking figures of the same run: the ego braked hard once, behind the slower car.
    assert r.hard_brakes == 1
    assert r.max_decel_mps2 > 4.0
