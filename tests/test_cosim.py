"""The two-way sync with the real SUMO and the real MuJoCo, without the behavior layer."""

from __future__ import annotations

import math

import pytest

from ego_sim import vtypes
from ego_sim.traffic import Traffic, ensure_net
from ego_sim.types import Controls, EgoPose
from ego_sim.world import World

DT_S = 0.05


@pytest.fixture
def cosim() -> tuple[Traffic, World]:
    traffic = Traffic(ensure_net(), seed=5, step_length_s=DT_S)
    road = traffic.road
    start = EgoPose(
        road.x_start_m + 200.0, road.lane_center_y_m[0], 0.0, 10.0, 0.0, vtypes.ego().length_m, vtypes.ego().width_m
    )
    traffic.add_ego(start)
    # A SUMO car behind the ego in its lane, wanting to go faster than the ego ever will.
    traffic.add_car("follower", lane=0, x_m=start.x_m - 25.0, speed_mps=10.0, keep_lane=True)
    # And one in the left lane, to check the mirror.
    traffic.add_car("left", lane=1, x_m=start.x_m + 10.0, speed_mps=7.0, keep_lane=True)
    world = World(road, ego_start=start)
    yield traffic, world
    traffic.close()


def _step(traffic: Traffic, world: World, speed_mps: float) -> tuple[dict[str, object], EgoPose]:
    vehicles = traffic.step()
    world.mirror(vehicles)
    world.step(Controls(speed_mps, 0.0), DT_S)
    pose = world.ego_pose()
    traffic.move_ego(pose)
    return {v.id: v for v in vehicles}, pose


def test_follower_brakes_for_the_mujoco_ego_and_never_hits_it(cosim: tuple[Traffic, World]) -> None:
    traffic, world = cosim
    follower_speeds, gaps, twin_errors = [], [], []
    collisions = 0
    pose = world.ego_pose()
    for k in range(int(12.0 / DT_S)):
        commanded = 10.0 if k * DT_S < 3.0 else 2.0  # cruise, then brake hard to 2 m/s
        moved_to = pose
        vehicles, pose = _step(traffic, world, commanded)
        collisions += len(traffic.collisions())
        twin = traffic.ego_twin_state()
        if twin is not None and k > 0:
            # SUMO's twin is where MuJoCo put the ego before this SUMO step.
            twin_errors.append(math.hypot(twin.x_m - moved_to.x_m, twin.y_m - moved_to.y_m))
        f = vehicles["follower"]
        follower_speeds.append(f.speed_mps)
        gaps.append(pose.x_m - f.x_m - (pose.length_m + f.length_m) / 2)
    assert pose.speed_mps == pytest.approx(2.0, abs=0.3)  # the MuJoCo car did brake
    assert follower_speeds[-1] < 3.0  # ... and SUMO's driver braked for it
    assert min(gaps) > 0.5
    assert collisions == 0
    assert world.ego_contacts() == []
    assert max(twin_errors) < 0.05
    # It stayed behind: a keep-lane follower does not overtake.
    assert gaps[-1] > 0


def test_mirrored_cars_sit_at_sumo_centres(cosim: tuple[Traffic, World]) -> None:
    traffic, world = cosim
    for _ in range(40):
        vehicles, _pose = _step(traffic, world, 10.0)
    handles = world._mj()
    slots = world.pool_slots()
    for vid, v in vehicles.items():
        body = handles.model.body(f"traffic_{slots[vid]}")
        pos = handles.data.xpos[body.id]
        assert math.hypot(pos[0] - v.x_m, pos[1] - v.y_m) < 0.01
        quat = handles.data.xquat[body.id]
        yaw = 2.0 * math.atan2(quat[3], quat[0])
        assert math.remainder(yaw - v.heading_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)
