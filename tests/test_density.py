"""Density episodes: the ego starts where it can stop, rates per distance need distance, jam density warns."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from test_campaign_executors import csv_rows
from test_report import write_campaign

from ego_sim.campaign.spec import load_spec
from ego_sim.campaign.worker import result_row
from ego_sim.episode import run_episode
from ego_sim.report.build import build_report
from ego_sim.report.density import density_pooled, density_rows, density_summary_text
from ego_sim.report.tables import MIN_KM_FOR_RATE, RATE_NOTE
from ego_sim.result import EpisodeResult
from ego_sim.spec import EpisodeSpec
from ego_sim.traffic.flows import (
    SAFE_SPEED_MARGIN,
    CarType,
    EgoStart,
    krauss_safe_speed_mps,
    plan_fill,
    safe_ego_speed_mps,
)
from ego_sim.types import EgoPose, RoadGeometry

ROAD = RoadGeometry(edge_id="road", x_start_m=0.0, x_end_m=3000.0, lane_center_y_m=(-4.8, -1.6), lane_width_m=3.2)
CAR = CarType(length_m=4.5, min_gap_m=2.5, decel_mps2=4.5, tau_s=1.0)
BLIND = EgoStart(blind_s=1.0, accel_mps2=2.5)


def test_safe_ego_speed_by_hand() -> None:
    # Far from anything it keeps its speed; 10 m behind a standing car, blind for 1 s and speeding up
    # at 2.5 m/s^2, Krauss with tau 1 + 1 s: -9 + sqrt(81 + 2 * 4.5 * (10 - 1.25)) = 3.74 m/s, x 0.95 - 2.5.
    assert safe_ego_speed_mps(1e6, 10.0, 13.0, CAR, BLIND) == 13.0
    expected = SAFE_SPEED_MARGIN * (-9.0 + (81.0 + 9.0 * 8.75) ** 0.5) - 2.5
    assert safe_ego_speed_mps(10.0, 0.0, 13.0, CAR, BLIND) == pytest.approx(expected)
    assert safe_ego_speed_mps(0.5, 0.0, 13.0, CAR, BLIND) == 0.0  # never negative
    assert safe_ego_speed_mps(10.0, 0.0, 13.0, CAR, EgoStart()) == pytest.approx(
        SAFE_SPEED_MARGIN * krauss_safe_speed_mps(10.0, 0.0, CAR)
    )  # no blind time: SUMO's own insertion speed


@pytest.mark.parametrize("seed", range(5))
def test_in_dense_traffic_the_ego_starts_no_faster_than_it_can_stop(seed: int) -> None:
    ego = EgoPose(150.0, ROAD.lane_center_y_m[0], 0.0, 13.0, 0.0, 4.5, 1.8)
    rng = np.random.default_rng(seed)
    plan, speed = plan_fill(ROAD, 100.0, (5.0, 10.0), rng, CAR, ego=ego, ego_clearance_m=20.0, ego_start=BLIND)
    assert speed is not None
    ahead = [c for c in plan if c.lane == 0 and c.x_m > ego.x_m]
    leader = min(ahead, key=lambda c: c.x_m)
    gap_m = leader.x_m - CAR.length_m / 2 - (ego.x_m + ego.length_m / 2) - CAR.min_gap_m
    assert speed == pytest.approx(safe_ego_speed_mps(gap_m, leader.speed_mps, 13.0, CAR, BLIND))
    assert speed < 13.0  # at 100 veh/km/lane the car ahead is too close for the cruise speed
    behind = max((c for c in plan if c.lane == 0 and c.x_m < ego.x_m), key=lambda c: c.x_m)
    gap_behind_m = ego.x_m - ego.length_m / 2 - (behind.x_m + CAR.length_m / 2) - CAR.min_gap_m
    assert behind.speed_mps <= SAFE_SPEED_MARGIN * krauss_safe_speed_mps(gap_behind_m, speed, CAR) + 1e-12


@pytest.mark.slow
def test_a_dense_episode_does_not_crash_before_its_first_decision() -> None:
    # Seed 1 at 100 veh/km/lane put the ego 15 m behind a nearly standing car at 13 m/s: a crash at 1.9 s.
    spec = EpisodeSpec(
        kind="density", density_veh_per_km_per_lane=100.0, band="fast", seed=1, duration_s=4.0,
        perception="ground_truth",
    )  # fmt: skip
    result = run_episode(spec)
    assert result.end_reason == "duration"
    assert result.crash is None


def _density_result(seed: int, distance_m: float, crash: str | None) -> EpisodeResult:
    labels = (("campaign", "d"), ("episode_id", f"d100-fast-r{seed:03d}"), ("repetition", str(seed)))
    spec = EpisodeSpec(kind="density", density_veh_per_km_per_lane=100.0, band="fast", seed=seed, labels=labels)
    return EpisodeResult.of(
        spec,
        crash=crash,
        crash_time_s=1.75 if crash else None,
        end_reason="crash" if crash else "duration",
        sim_time_s=20.0,
        distance_m=distance_m,
    )


def test_crashes_per_100km_need_enough_distance(tmp_path: Path) -> None:
    # One crash in a 21 m drive is no rate (it read 4766 per 100 km): blank, with a note below the table.
    write_campaign(tmp_path, [_density_result(0, 21.0, "rear")])
    rows = csv_rows(tmp_path / "episodes.csv")
    assert density_rows(rows)[0]["crashes_per_100km"] is None
    (pooled,) = density_pooled(rows)
    assert pooled["crashes"] == 1
    assert pooled["crashes_per_100km"] is None
    assert pooled["crashes_per_100km_low"] is None
    assert RATE_NOTE in density_summary_text(rows)
    build_report(tmp_path)
    assert RATE_NOTE in (tmp_path / "report.html").read_text()
    with_distance = [_density_result(1, MIN_KM_FOR_RATE * 1000.0, None), _density_result(2, 21.0, "rear")]
    (enough,) = density_pooled(
        [{k: "" if v is None else str(v) for k, v in result_row(r).items()} for r in with_distance]
    )
    assert enough["crashes_per_100km"] == pytest.approx(100.0 / 1.021, abs=1e-3)


def test_a_density_beyond_jam_density_warns(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    spec = tmp_path / "jam.toml"
    spec.write_text(
        'name = "jam"\nkind = "density"\nbands = ["fast"]\nduration_s = 1.0\n'
        "densities_veh_per_km_per_lane = [30, 150]\n"
    )
    with caplog.at_level(logging.WARNING, logger="ego_sim"):
        load_spec(spec)
    (record,) = caplog.records
    assert record.getMessage().startswith(f"{spec}:5: densities_veh_per_km_per_lane[1]: 150 veh/km/lane is beyond")
    assert "jam density, 143 veh/km/lane" in record.getMessage()
