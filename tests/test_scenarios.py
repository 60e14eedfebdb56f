"""The scenario library (ego_sim.scenarios): each event happens at its moment, with ground truth and real SUMO."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ego_sim import scenarios
from ego_sim.episode import run_episode
from ego_sim.regions import RegionGeometry, classify
from ego_sim.scenario import paper_scenario
from ego_sim.scenarios import ScenarioParam, register
from ego_sim.scenarios.library import CUT_IN_SETTLE_DECEL_MPS2, PREPARE_AHEAD_M
from ego_sim.spec import ALL_CONFIGS, BANDS, EpisodeSpec
from ego_sim.types import CONFIG_REGIONS, EgoPose, RoadGeometry

DT = 0.05
LENGTH_M = 4.5
Track = dict[float, tuple[float, float, float, int]]  # time -> (centre x [m], y [m], speed [m/s], lane)


def _fcd(path: Path) -> dict[str, Track]:
    """Every vehicle's centre x, y, speed and lane per time step, from SUMO's FCD output (front bumper there)."""
    out: dict[str, Track] = {}
    for _, el in ET.iterparse(path):
        if el.tag != "timestep":
            continue
        t = round(float(el.get("time", "0")), 3)
        for v in el.iter("vehicle"):
            lane = int(v.get("lane", "_-1").rsplit("_", 1)[1])
            out.setdefault(v.get("id", ""), {})[t] = (
                float(v.get("x", "0")) - LENGTH_M / 2, float(v.get("y", "0")), float(v.get("speed", "0")), lane
            )  # fmt: skip
        el.clear()
    return out


def _play(
    tmp_path: Path, name: str, band: str = "slow", seed: int = 3, **params: float
) -> tuple[float, dict[str, Track]]:
    spec = EpisodeSpec(
        kind="scenarios", scenario=name, band=band, seed=seed, perception="ground_truth", duration_s=20.0,
        params=tuple((k, v, v) for k, v in params.items()), sumo_output_dir=tmp_path / "sumo",
    )  # fmt: skip
    r = run_episode(spec)
    assert r.end_reason in ("duration", "crash"), r.end_reason
    assert r.event_time_s is not None, "the event never happened"
    # SUMO writes a step's FCD under the time the step began; simulation.getTime() after the step (the
    # director's clock) is when it ended. So the director saw the scene at FCD time event - DT, and what it
    # commanded then shows in FCD time event.
    return round(r.event_time_s - DT, 3), _fcd(tmp_path / "sumo" / "fcd.xml")


def _gap_m(rear: tuple[float, ...], front: tuple[float, ...]) -> float:
    return front[0] - rear[0] - LENGTH_M


def test_the_library_has_its_five_scenarios_and_refuses_a_second_of_a_name() -> None:
    assert scenarios.names() == ("cut_in", "cut_out", "braking_leader", "slow_left", "merge_behind")
    with pytest.raises(ValueError, match="already registered"):
        register("cut_in", "again", (ScenarioParam("x", 0, 1, "m", "x"),))(lambda *a: ((), None))  # type: ignore[arg-type,return-value]


def test_a_parameter_drawn_per_seed_stays_in_its_range_and_an_override_changes_nothing_else() -> None:
    kind = scenarios.get("cut_in")
    a = kind.draw({}, np.random.default_rng(1))
    b = kind.draw({"time_gap_s": (1.2, 1.2)}, np.random.default_rng(1))
    assert 1.0 <= a["time_gap_s"] <= 2.5
    assert b["time_gap_s"] == 1.2
    assert a["speed_delta_mps"] == b["speed_delta_mps"]


@pytest.mark.slow
@pytest.mark.parametrize("band", ["slow", "fast"])
def test_cut_in_starts_when_the_gap_reaches_its_time_gap_and_ends_in_the_ego_lane(tmp_path: Path, band: str) -> None:
    seen, fcd = _play(tmp_path, "cut_in", band, time_gap_s=1.2, speed_delta_mps=2.0)
    ego, car = fcd["ego"], fcd["cut_in"]
    before = round(seen - DT, 3)
    assert _gap_m(ego[seen], car[seen]) >= 1.2 * ego[seen][2]
    assert _gap_m(ego[before], car[before]) < 1.2 * ego[before][2]
    assert all(c[1] == car[0.0][1] for t, c in car.items() if t <= seen)  # in the middle of the left lane until then
    assert car[round(seen + DT, 3)][1] < car[seen][1]  # then it moves across,
    assert car[round(seen + 3.5, 3)][3] == 0  # within SUMO's lane-change duration (3 s)
    # and slows at 2 m/s^2 towards its band speed.
    v0, v1 = car[seen][2], car[round(seen + 1.0, 3)][2]
    assert v0 - v1 == pytest.approx(CUT_IN_SETTLE_DECEL_MPS2 * 1.0, abs=0.15)


@pytest.mark.slow
def test_cut_out_moves_the_leader_out_at_its_reveal_gap(tmp_path: Path) -> None:
    seen, fcd = _play(tmp_path, "cut_out", "fast", reveal_gap_s=2.0, revealed_speed_mps=0.0)
    lead, rev = fcd["leader"], fcd["revealed"]
    assert _gap_m(lead[seen], rev[seen]) <= 2.0 * lead[seen][2]
    before = round(seen - DT, 3)
    assert _gap_m(lead[before], rev[before]) > 2.0 * lead[before][2]
    assert lead[seen][1] == lead[0.0][1]
    assert lead[round(seen + DT, 3)][1] > lead[seen][1]
    assert lead[round(seen + 3.5, 3)][3] == 1
    assert rev[seen][2] == pytest.approx(0.0, abs=0.01)  # the revealed car (all but) stands


@pytest.mark.slow
@pytest.mark.parametrize(("decel", "final"), [(6.0, 0.0), (3.0, 2.0)])
def test_braking_leader_brakes_at_its_time_with_its_deceleration(tmp_path: Path, decel: float, final: float) -> None:
    seen, fcd = _play(tmp_path, "braking_leader", "fast", brake_at_s=5.0, decel_mps2=decel, final_speed_mps=final)
    assert seen + DT == pytest.approx(5.0, abs=DT / 2)
    lead = fcd["leader"]
    v0 = lead[seen][2]
    assert lead[round(seen - 1.0, 3)][2] == pytest.approx(v0, abs=1e-6)  # cruising until then
    for after_s in (0.5, 1.0):
        assert lead[round(seen + DT + after_s, 3)][2] == pytest.approx(max(final, v0 - decel * after_s), abs=1e-3)
    assert lead[round(seen + 8.0, 3)][2] == pytest.approx(final, abs=1e-3)


@pytest.mark.slow
def test_slow_left_brakes_the_left_car_once_the_ego_is_beside_the_car_it_passes(tmp_path: Path) -> None:
    seen, fcd = _play(tmp_path, "slow_left", "slow", decel_mps2=4.0, slow_speed_mps=1.0)
    ego, passed, left = fcd["ego"], fcd["passed"], fcd["ahead_left"]
    road = _road()
    assert road.lane_of(ego[seen][1]) == 1
    assert abs(passed[seen][0] - ego[seen][0]) <= 6.0 + 1e-6
    before = round(seen - DT, 3)
    assert road.lane_of(ego[before][1]) == 0 or abs(passed[before][0] - ego[before][0]) > 6.0
    v0 = left[seen][2]
    assert left[round(seen + DT + 0.5, 3)][2] == pytest.approx(v0 - 4.0 * 0.5, abs=1e-3)


@pytest.mark.slow
def test_merge_behind_speeds_the_car_behind_up_as_the_ego_comes_up_to_the_slower_car(tmp_path: Path) -> None:
    seen, fcd = _play(tmp_path, "merge_behind", "fast", closing_speed_mps=6.0)
    ego, lead, fast = fcd["ego"], fcd["leader"], fcd["fast"]
    before = round(seen - DT, 3)
    assert lead[seen][0] - ego[seen][0] <= PREPARE_AHEAD_M < lead[before][0] - ego[before][0]
    assert fast[seen][2] == pytest.approx(fast[0.0][2], abs=1e-6)  # at the ego's speed until then
    # SUMO accelerates it at its accel, 2.6 m/s^2, from the step after the director saw the scene.
    assert fast[round(seen + DT + 1.0, 3)][2] == pytest.approx(fast[seen][2] + 2.6 * (1.0 + DT), abs=1e-3)


@pytest.mark.slow
def test_a_scenario_episode_is_the_same_for_the_same_seed(tmp_path: Path) -> None:
    spec = EpisodeSpec(
        kind="scenarios", scenario="cut_in", band="fast", seed=11, perception="ground_truth", duration_s=8
    )
    a, b = run_episode(spec).as_row(), run_episode(spec).as_row()
    for row in (a, b):
        row.pop("wall_time_s")
    assert a == b
    other = run_episode(replace(spec, seed=12)).as_row()
    other.pop("wall_time_s")
    assert other != a


# ----------------------------------------------------------------------------- uniform placement


def _road() -> RoadGeometry:
    return RoadGeometry(edge_id="road", x_start_m=0.0, x_end_m=3000.0, lane_width_m=3.2, lane_center_y_m=(-4.8, -1.6))


@pytest.mark.parametrize("band", ["slow", "fast"])
def test_uniform_placement_puts_every_car_in_its_region_at_the_first_decision(band: str) -> None:
    geometry, road = RegionGeometry(), _road()
    seen_near_border = False
    for config in ALL_CONFIGS:
        for seed in range(20):
            sc = paper_scenario(config, BANDS[band], road, np.random.default_rng(seed), placement="uniform")
            ego_x = sc.ego_start.x_m + sc.ego_cruise_mps * 1.0
            xy = np.array([[c.x_m + c.speed_mps * 1.0 - ego_x, road.lane_center_y_m[c.lane] + 4.8] for c in sc.cars])
            regions = classify(xy, road.lane_width_m, geometry) if len(xy) else []
            assert regions == [c.region for c in sc.cars]
            wanted = [r for r, letter in zip(CONFIG_REGIONS, config, strict=True) if letter == "F"]
            assert sorted(c.region for c in sc.cars) == sorted(wanted)
            for c, (x, _) in zip(sc.cars, xy, strict=True):
                if c.region == "W" and abs(x) > geometry.beside_half_m - 1.0:
                    seen_near_border = True
    assert seen_near_border  # not the centre placement: cars reach their regions' borders


def test_centre_placement_is_unchanged_by_the_placement_option() -> None:
    road = _road()
    a = paper_scenario("FFFF", BANDS["fast"], road, np.random.default_rng(5))
    b = paper_scenario("FFFF", BANDS["fast"], road, np.random.default_rng(5), placement="centre")
    assert a == b


def test_ego_pose_is_the_paper_scenes_start() -> None:
    sc = paper_scenario("FTTT", BANDS["slow"], _road(), np.random.default_rng(0), placement="uniform")
    assert isinstance(sc.ego_start, EgoPose)
    assert sc.ego_start.x_m == pytest.approx(80.0)
    assert math.isclose(sc.ego_start.speed_mps, 8.0)
