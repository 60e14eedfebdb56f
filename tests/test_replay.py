"""A run's SUMO output replays the run in SUMO: every vehicle, where it was, and only the collisions that happened.

Each test runs a real SUMO (libsumo, in this process) with an output
directory, then the user's command ``sumo -c DIR/replay.sumocfg`` (the
eclipse-sumo binary) with its own FCD and collision output, and compares the
replay with the run's FCD record, record by record.
"""

from __future__ import annotations

import csv
import math
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from ego_sim.cli import main
from ego_sim.episode import run_episode
from ego_sim.paths import DEFAULT_RULES
from ego_sim.spec import EpisodeSpec
from ego_sim.traffic.conventions import EGO_ID, SHADOW_ID, front_from_centre
from ego_sim.traffic.net import ensure_net, sumo_home
from ego_sim.traffic.replay import COLLISION_FILE, FCD_FILE, REPLAY_FILE
from ego_sim.traffic.sim import Traffic
from ego_sim.types import EgoPose, VehicleState

DT_S = 0.05
TOLERANCE_M = 0.01
"""Replayed positions against recorded ones [m]: the issue asks 0.1 m; a replay a step late is off by speed x 0.05 s."""

Record = tuple[float, float, float, str]  # front bumper x, y [m], speed [m/s], type
Key = tuple[float, str]  # FCD time [s], vehicle id


def read_fcd(path: Path) -> dict[Key, Record]:
    """Every (time, id) of an FCD file: SUMO's x, y (the front bumper), speed and type."""
    records: dict[Key, Record] = {}
    time_s = math.nan
    for _, el in ET.iterparse(path, events=("start",)):
        if el.tag == "timestep":
            time_s = round(float(el.get("time", "nan")), 3)
        elif el.tag == "vehicle":
            x_m, y_m, speed_mps = (float(el.get(name, "nan")) for name in ("x", "y", "speed"))
            records[(time_s, el.get("id", ""))] = (x_m, y_m, speed_mps, el.get("type", ""))
    return records


def collision_pairs(path: Path) -> set[tuple[str, str]]:
    return {(c.get("collider", ""), c.get("victim", "")) for c in ET.parse(path).getroot().iter("collision")}


def replay(out: Path, tmp_path: Path) -> tuple[dict[Key, Record], set[tuple[str, str]]]:
    """Run ``sumo -c out/replay.sumocfg`` from elsewhere; its FCD records and collision pairs."""
    fcd, collisions = tmp_path / "replay_fcd.xml", tmp_path / "replay_collisions.xml"
    cmd = [str(sumo_home() / "bin" / "sumo"), "-c", str(out / REPLAY_FILE), "--fcd-output", str(fcd)]
    cmd += ["--collision-output", str(collisions), "--precision", "6"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, check=False, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return read_fcd(fcd), collision_pairs(collisions)


def assert_replays(out: Path, tmp_path: Path) -> dict[Key, Record]:
    """The replay has every record of the run and no other, at the recorded positions; only real collisions.

    Returns the run's records.
    """
    recorded = read_fcd(out / FCD_FILE)
    assert recorded, "the run wrote no FCD"
    assert all(vid != SHADOW_ID for _, vid in recorded)  # a stand-in, not a vehicle of the scene
    replayed, collisions = replay(out, tmp_path)
    missing, extra = recorded.keys() - replayed.keys(), replayed.keys() - recorded.keys()
    assert not missing, sorted(missing)[:5]
    assert not extra, sorted(extra)[:5]
    errors_m = [math.hypot(recorded[k][0] - replayed[k][0], recorded[k][1] - replayed[k][1]) for k in recorded]
    assert max(errors_m) < TOLERANCE_M
    # SUMO 1.28's fcd-replay device inserts a vehicle at SUMO's default depart speed, not the recorded
    # one: from its second record on, the replayed speed is the recorded speed.
    first_s = {vid: t for t, vid in sorted(recorded, reverse=True)}
    speeds = [(recorded[k][2], replayed[k][2]) for k in recorded if k[0] > first_s[k[1]]]
    assert speeds
    assert all(r == pytest.approx(p, abs=1e-5) for r, p in speeds)
    real = {pair for pair in collision_pairs(out / COLLISION_FILE) if SHADOW_ID not in pair}
    assert collisions == real
    return recorded


# ---------------------------------------------------------------- the bridge's output directory


def pose(x_m: float, y_m: float, speed_mps: float, size_m: tuple[float, float] = (4.5, 1.8)) -> EgoPose:
    return EgoPose(x_m, y_m, 0.0, speed_mps, 0.0, *size_m)


# 4.5 m x 1.8 m: the ego type's size; 5.0 m x 2.0 m: SUMO gives the twin a private type "ego@ego"
@pytest.mark.parametrize("size_m", [(4.5, 1.8), (5.0, 2.0)])
def test_a_real_collision_replays_and_the_shadows_do_not(size_m: tuple[float, float], tmp_path: Path) -> None:
    out = tmp_path / "sumo"
    reported = []
    with Traffic(ensure_net(), seed=7, step_length_s=DT_S, output_dir=out) as t:
        road = t.road
        y0, border = road.lane_center_y_m[0], road.lane_borders_y_m(0)[1]
        t.add_ego(pose(100.0, y0, 8.0, size_m))
        t.add_car("beside", lane=1, x_m=100.0, speed_mps=8.0)  # where the shadow will appear
        t.add_car("stopped", lane=1, x_m=150.0, speed_mps=0.0)
        t.add_car("rammer", lane=1, x_m=115.0, speed_mps=10.0)
        t.command_speed("rammer", 10.0, checked=False)  # drives into the stopped car
        for k in range(100):
            y = y0 if k < 10 else border - 0.3  # from step 10 on, the twin reaches into lane 1: a shadow there
            t.move_ego(pose(100.0 + 8.0 * DT_S * (k + 1), y, 8.0, size_m))
            t.step()
            reported += t.collisions()
    assert {(c.collider, c.victim) for c in reported} == {("rammer", "stopped")}
    # SUMO's own collision record of the run has the shadow running into "beside" ...
    assert any(SHADOW_ID in pair for pair in collision_pairs(out / COLLISION_FILE))
    # ... and the replay has every vehicle where it was, and the one real collision
    recorded = assert_replays(out, tmp_path)
    assert {vid for _, vid in recorded} == {EGO_ID, "beside", "stopped", "rammer"}
    assert {typ for (_, vid), (*_, typ) in recorded.items() if vid == EGO_ID} == {
        "ego" if size_m == (4.5, 1.8) else "ego@ego"
    }
    assert len({t for t, _ in recorded}) == 100
    assert (out / REPLAY_FILE).read_text().count("<end value=") == 1


def _flow_states(output_dir: Path | None) -> list[tuple[VehicleState, ...]]:
    with Traffic(ensure_net(), seed=4, step_length_s=DT_S, output_dir=output_dir) as t:
        y0 = t.road.lane_center_y_m[0]
        t.add_ego(pose(300.0, y0, 6.0))
        t.add_flows(40.0, (5.0, 10.0), np.random.default_rng(4))
        states = []
        for k in range(200):
            y = y0 + 1.2 * math.sin(k / 40.0)  # in and out of lane 1: a shadow comes and goes
            t.move_ego(pose(300.0 + 6.0 * DT_S * (k + 1), y, 6.0))
            states.append(t.step())
        return states


def test_writing_the_outputs_does_not_change_the_traffic(tmp_path: Path) -> None:
    assert _flow_states(tmp_path / "sumo") == _flow_states(None)


# ---------------------------------------------------------------- whole episodes


@pytest.mark.slow
def test_an_overtaking_episode_replays_as_it_ran(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, trace = tmp_path / "sumo", tmp_path / "trace.csv"
    argv = ["run", "--config", "FTTT", "--band", "fast", "--seed", "3", "--perception", "ground_truth"]
    assert main([*argv, "--sumo-output", str(out), "--trace", str(trace)]) == 0
    capsys.readouterr()
    with trace.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert {row["lane"] for row in rows} >= {"0", "1"}  # the ego overtook: out to lane 1 and its shadow with it
    recorded = assert_replays(out, tmp_path)
    # The twin's record at FCD time t is the MuJoCo ego of the trace row at t (the run ends before the
    # twin is moved to the last row's pose); SUMO's x, y are the front bumper, the trace's the centre.
    for row in rows[:-1]:
        fx, fy, *_ = recorded[(round(float(row["time_s"]), 3), EGO_ID)]
        ex, ey = front_from_centre(float(row["x_m"]), float(row["y_m"]), float(row["heading_rad"]), 4.5)
        assert math.hypot(fx - ex, fy - ey) < 1e-3


@pytest.mark.slow
def test_a_dense_episode_replays_every_vehicle(tmp_path: Path) -> None:
    out = tmp_path / "sumo"
    spec = EpisodeSpec(
        kind="density", density_veh_per_km_per_lane=100.0, band="fast", seed=7, perception="ground_truth",
        duration_s=15.0, rules=DEFAULT_RULES, sumo_output_dir=out,
    )  # fmt: skip
    result = run_episode(spec)
    assert not result.end_reason.startswith("error"), result.end_reason
    recorded = assert_replays(out, tmp_path)
    # 100 veh/km/lane on 2 lanes of 3 km, and the inflow: the replay of the issue had 8 of 593
    assert len({vid for _, vid in recorded}) > 550
