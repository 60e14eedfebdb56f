"""The MuJoCo world with real MuJoCo: the ego car's physics, the traffic pool, contacts."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from ego_sim.errors import EpisodeError, UserError
from ego_sim.types import Controls, EgoPose, RoadGeometry, VehicleState
from ego_sim.world import CarParams, World
from ego_sim.world.scene import (
    DASH_AHEAD_M,
    DASH_BEHIND_M,
    DASH_DRAWN_BEHIND_M,
    DASH_LENGTH_M,
    DASH_PERIOD_M,
    GROUP_MARKING,
    GROUP_PARKED,
    PARK_Z_M,
    TRAFFIC_HEIGHT_M,
)

ROAD = RoadGeometry("road", 0.0, 1000.0, (-4.8, -1.6), 3.2)
STEP_S = 0.05


def start(x_m: float = 20.0, y_m: float = -4.8, speed_mps: float = 10.0, heading_rad: float = 0.0) -> EgoPose:
    return EgoPose(x_m, y_m, heading_rad, speed_mps, 0.0, 4.5, 1.8)


def car(vid: str, x_m: float, y_m: float = -4.8, heading_rad: float = 0.0, length_m: float = 4.5) -> VehicleState:
    return VehicleState(vid, x_m, y_m, heading_rad, 0.0, length_m, 1.8, 0)


def drive(world: World, controls: Controls, seconds: float) -> None:
    for _ in range(round(seconds / STEP_S)):
        world.step(controls, STEP_S)


def geom_pose(world: World, vid: str) -> tuple[np.ndarray, float, np.ndarray]:
    """World position, yaw and size of the pool geom that mirrors ``vid``."""
    h = world._mj()
    g = world._pool_geom[world.pool_slots()[vid]]
    mat = h.data.geom_xmat[g].reshape(3, 3)
    return h.data.geom_xpos[g].copy(), math.atan2(mat[1, 0], mat[0, 0]), h.model.geom_size[g].copy()


def test_cruise_covers_twenty_metres_in_two_seconds() -> None:
    world = World(ROAD, ego_start=start(speed_mps=10.0))
    drive(world, Controls(10.0, 0.0), 1.0)  # settle
    x0 = world.ego_pose().x_m
    drive(world, Controls(10.0, 0.0), 2.0)
    pose = world.ego_pose()
    assert world.time_s == pytest.approx(3.0, abs=1e-9)
    assert pose.x_m - x0 == pytest.approx(20.0, rel=0.01)
    assert pose.y_m == pytest.approx(-4.8, abs=1e-3)
    assert pose.heading_rad == pytest.approx(0.0, abs=1e-4)
    assert (pose.length_m, pose.width_m) == (4.5, 1.8)


@pytest.mark.parametrize("target_mps", [3.5, 8.0])
def test_commanded_speed_is_tracked_from_rest(target_mps: float) -> None:
    world = World(ROAD, ego_start=start(speed_mps=0.0))
    drive(world, Controls(target_mps, 0.0), 6.0)
    assert world.ego_pose().speed_mps == pytest.approx(target_mps, rel=0.02)


def test_acceleration_and_braking_are_bounded_by_the_servo_torques() -> None:
    car_params = CarParams()
    world = World(ROAD, ego_start=start(speed_mps=0.0))
    drive(world, Controls(10.0, 0.0), 1.0)
    # two rear wheels at their torque limit: a = 2 T / (r m) = 2 * 800 / (0.32 * 1510) = 3.3 m/s^2
    a_max = 2 * car_params.max_wheel_torque_nm / (car_params.wheel_radius_m * car_params.total_mass_kg)
    assert world.ego_pose().speed_mps == pytest.approx(a_max * 1.0, rel=0.1)
    drive(world, Controls(10.0, 0.0), 5.0)
    drive(world, Controls(0.0, 0.0), 3.0)
    assert abs(world.ego_pose().speed_mps) < 0.05


def test_yaw_rate_follows_the_kinematic_bicycle() -> None:
    world = World(ROAD, ego_start=start(speed_mps=10.0))
    delta = 0.05
    drive(world, Controls(10.0, delta), 3.0)
    pose = world.ego_pose()
    expected = pose.speed_mps * math.tan(delta) / CarParams().wheelbase_m  # 0.185 rad/s
    assert pose.yaw_rate_radps == pytest.approx(expected, rel=0.02)
    assert pose.speed_mps == pytest.approx(10.0, rel=0.01)


def test_right_steer_turns_right() -> None:
    world = World(ROAD, ego_start=start(speed_mps=5.0))
    drive(world, Controls(5.0, -0.1), 2.0)
    assert world.ego_pose().yaw_rate_radps < 0
    assert world.ego_pose().heading_rad < 0


def test_car_stays_on_the_road_plane() -> None:
    world = World(ROAD, ego_start=start(speed_mps=8.0))
    heights, tilts = [], []
    for controls in (Controls(8.0, 0.1), Controls(8.0, -0.1), Controls(0.0, 0.0), Controls(10.0, 0.0)):
        for _ in range(30):
            world.step(controls, STEP_S)
            heights.append(world.ego_z_m)
            tilts.extend(world.ego_roll_pitch_rad())
    assert max(abs(z) for z in heights) < 0.005  # tyres sink ~0.2 mm into the soft contact
    assert max(abs(t) for t in tilts) < 0.01


def test_heading_of_the_start_pose_is_kept() -> None:
    world = World(ROAD, ego_start=start(speed_mps=5.0, heading_rad=0.3))
    drive(world, Controls(5.0, 0.0), 1.0)
    pose = world.ego_pose()
    assert pose.heading_rad == pytest.approx(0.3, abs=2e-3)
    assert pose.x_m - 20.0 == pytest.approx(5.0 * math.cos(0.3), rel=0.02)
    assert pose.y_m + 4.8 == pytest.approx(5.0 * math.sin(0.3), rel=0.02)


def test_mirrored_car_sits_at_its_centre_and_heading() -> None:
    world = World(ROAD, ego_start=start())
    world.mirror([car("a", 60.0, -4.8, 0.0, 4.0), car("b", 85.5, -1.6, 0.25, 5.2)])
    for vid, x, y, heading, length in (("a", 60.0, -4.8, 0.0, 4.0), ("b", 85.5, -1.6, 0.25, 5.2)):
        pos, yaw, size = geom_pose(world, vid)
        assert np.hypot(pos[0] - x, pos[1] - y) < 0.01
        assert pos[2] == pytest.approx(TRAFFIC_HEIGHT_M / 2)
        assert yaw == pytest.approx(heading, abs=1e-9)
        assert size[:2] == pytest.approx((length / 2, 0.9))


def test_mirror_follows_a_moving_car_and_keeps_its_slot() -> None:
    world = World(ROAD, ego_start=start())
    world.mirror([car("a", 60.0)])
    slot = world.pool_slots()["a"]
    world.step(Controls(10.0, 0.0), STEP_S)
    world.mirror([car("a", 60.4)])
    assert world.pool_slots()["a"] == slot
    assert geom_pose(world, "a")[0][0] == pytest.approx(60.4)


def test_leaving_vehicles_free_their_slot() -> None:
    world = World(ROAD, ego_start=start(), pool_size=4)
    world.mirror([car("a", 60.0), car("b", 80.0)])
    slots = world.pool_slots()
    world.mirror([car("b", 80.0)])
    assert world.pool_slots() == {"b": slots["b"]}
    h = world._mj()
    g = world._pool_geom[slots["a"]]
    assert h.data.geom_xpos[g][2] == pytest.approx(PARK_Z_M)
    assert h.model.geom_contype[g] == 0
    assert h.model.geom_group[g] == GROUP_PARKED  # neither drawn nor ray-cast
    world.mirror([car("b", 80.0), car("c", 100.0)])
    assert world.pool_slots() == {"b": slots["b"], "c": slots["a"]}


def test_each_car_moves_its_own_body_whatever_the_order_or_the_slots() -> None:
    world = World(ROAD, ego_start=start(), pool_size=4)
    world.mirror([car("a", 60.0), car("b", 70.0), car("c", 80.0)])
    world.mirror([car("a", 61.0), car("c", 81.0)])  # b leaves: a and c are in slots 0 and 2
    world.mirror([car("c", 82.0), car("d", 95.0), car("a", 62.0)])  # d takes b's slot; the order changes
    for _ in range(2):  # the same cars again, moving
        world.mirror([car("c", 83.0), car("d", 96.0), car("a", 63.0)])
    assert world.pool_slots() == {"a": 0, "c": 2, "d": 1}
    for vid, x in (("a", 63.0), ("c", 83.0), ("d", 96.0)):
        assert geom_pose(world, vid)[0][0] == pytest.approx(x)
    assert geom_pose(world, "d")[0][2] == pytest.approx(TRAFFIC_HEIGHT_M / 2)  # switched on, out of the park


def test_pool_grows_by_doubling_and_keeps_the_ego_state() -> None:
    world = World(ROAD, ego_start=start(), pool_size=2)
    drive(world, Controls(10.0, 0.02), 1.0)
    before = world.ego_pose()
    cars = [car(f"v{i}", 40.0 + 10 * i) for i in range(5)]
    world.mirror(cars)
    assert world.pool_size == 8
    assert world.ego_pose() == before
    for c in cars:
        assert geom_pose(world, c.id)[0][0] == pytest.approx(c.x_m)
    drive(world, Controls(10.0, 0.02), 0.5)
    assert world.ego_pose().x_m > before.x_m + 4.0


def test_mirror_rejects_duplicate_ids() -> None:
    world = World(ROAD, ego_start=start())
    with pytest.raises(EpisodeError, match="twice"):
        world.mirror([car("a", 60.0), car("a", 70.0)])


def test_driving_into_a_mirrored_car_is_a_contact_with_its_id() -> None:
    world = World(ROAD, ego_start=start(x_m=20.0, speed_mps=5.0))
    # lead's rear bumper at 30 - 2.25 = 27.75 m, ego's front at 22.25 m: 5.5 m to close at 5 m/s = 1.1 s
    world.mirror([car("lead", 30.0), car("beside", 20.0, -1.6)])
    first = None
    for _ in range(40):
        world.step(Controls(5.0, 0.0), STEP_S)
        if world.ego_contacts():
            first = world.time_s
            break
    assert first == pytest.approx(1.1, abs=STEP_S + 1e-9)
    contacts = world.ego_contacts()
    assert [c.other_id for c in contacts] == ["lead"]
    assert contacts[0].x_m == pytest.approx(27.75, abs=0.05)
    assert -5.7 <= contacts[0].y_m <= -3.9
    assert contacts[0].depth_m > 0


def test_a_car_in_the_next_lane_is_no_contact() -> None:
    world = World(ROAD, ego_start=start(speed_mps=5.0))
    world.mirror([car("beside", 22.0, -1.6)])
    drive(world, Controls(5.0, 0.0), 1.0)
    assert world.ego_contacts() == []


def test_same_inputs_give_identical_trajectories() -> None:
    def run() -> EgoPose:
        world = World(ROAD, ego_start=start(speed_mps=6.0))
        for i in range(40):
            world.mirror([car("a", 80.0 + 0.3 * i)])
            world.step(Controls(6.0 + 0.05 * i, 0.02 * math.sin(i / 5)), STEP_S)
        return world.ego_pose()

    assert run() == run()


@pytest.mark.parametrize("dt", [0.0, -0.001, 0.05])
def test_bad_physics_step_is_a_user_error(dt: float) -> None:
    with pytest.raises(UserError, match="physics step"):
        World(ROAD, ego_start=start(), physics_dt_s=dt)


def test_dashes_between_the_lanes_follow_the_ego_along_the_road() -> None:
    world = World(ROAD, ego_start=start(x_m=480.0, speed_mps=10.0))
    for _ in range(2):
        h = world._mj()
        x_ego = world.ego_pose().x_m
        ids = world._dash_geom.reshape(-1)
        pos = h.data.geom_xpos[ids]
        shown = pos[pos[:, 2] > 0]
        assert shown[:, 1] == pytest.approx(ROAD.lane_borders_y_m(0)[1])
        starts = np.sort(shown[:, 0]) - DASH_LENGTH_M / 2  # dashes start every period from the edge's start
        assert np.allclose(np.remainder(starts - ROAD.x_start_m, DASH_PERIOD_M), 0.0, atol=1e-9)
        wanted = np.arange(0.0, ROAD.x_end_m, DASH_PERIOD_M)
        wanted = wanted[(wanted > x_ego - DASH_BEHIND_M) & (wanted < x_ego + DASH_AHEAD_M - DASH_PERIOD_M)]
        assert set(np.round(wanted, 6)) <= set(np.round(starts, 6))
        drive(world, Controls(10.0, 0.0), 3.0)  # 30 m on: the window moves


def test_only_dashes_someone_can_see_are_drawn() -> None:
    world = World(ROAD, ego_start=start(x_m=480.0, speed_mps=10.0))
    for _ in range(3):
        h = world._mj()
        x_ego = world.ego_pose().x_m
        ids = world._dash_geom.reshape(-1)
        end = h.data.geom_xpos[ids, 0] + h.model.geom_size[ids, 0]
        group = h.model.geom_group[ids]
        assert set(group.tolist()) == {GROUP_MARKING, GROUP_PARKED}
        assert (end[group == GROUP_PARKED] < x_ego - DASH_DRAWN_BEHIND_M).all()
        assert (end[group == GROUP_MARKING] > x_ego - DASH_DRAWN_BEHIND_M - DASH_PERIOD_M).all()
        drive(world, Controls(10.0, 0.0), 1.3)


def test_no_dashes_past_the_end_of_the_road() -> None:
    world = World(ROAD, ego_start=start(x_m=ROAD.x_end_m - 20.0))
    h = world._mj()
    pos = h.data.geom_xpos[world._dash_geom.reshape(-1)]
    size = h.model.geom_size[world._dash_geom.reshape(-1)]
    shown = pos[:, 2] > 0
    assert (pos[shown, 0] + size[shown, 0]).max() == pytest.approx(ROAD.x_end_m)


# ------------------------------------------------------------------------------- reuse


def _model_arrays(world: World) -> dict[str, np.ndarray]:
    m = world._mj().model
    out = {}
    for name in dir(m):
        value = getattr(m, name, None) if not name.startswith("_") else None
        if isinstance(value, np.ndarray) and value.dtype != object:
            out[name] = value.copy()
    for name in ("meaninertia", "meanmass", "meansize", "extent", "center"):  # extent sets the render's clip planes
        out[f"stat.{name}"] = np.array(getattr(m.stat, name))
    return out


def _play(world: World, lead_x_m: float) -> list[tuple[float, ...]]:
    """A few seconds with cars around, a touch of steering and a rear-end contact: every pose and contact."""
    trace = []
    for k in range(60):
        t = k * STEP_S
        cars = [car("lead", lead_x_m + 2.0 * t), car("beside", lead_x_m - 8.0 + 9.0 * t, -1.6)]
        world.mirror(cars[: 1 + (k > 20)])
        world.step(Controls(12.0, 0.05 * math.sin(k / 7)), STEP_S)
        p = world.ego_pose()
        trace.append((p.x_m, p.y_m, p.heading_rad, p.speed_mps, p.yaw_rate_radps, world.ego_z_m))
        trace.extend((c.x_m, c.y_m, c.depth_m) for c in world.ego_contacts())
    return trace


@pytest.mark.parametrize("heading_rad", [0.0, 0.02])
def test_reset_world_is_a_fresh_world_bit_for_bit(heading_rad: float) -> None:
    first = start(x_m=120.0, y_m=-1.6)
    again = start(x_m=437.3, y_m=-4.8, speed_mps=7.5, heading_rad=heading_rad)
    used = World(ROAD, ego_start=first)
    _play(used, 135.0)  # cars mirrored, contacts, the pool's boxes resized
    used._mj()  # the dashes' window follows the ego
    used.reset(again)
    fresh = World(ROAD, ego_start=again)
    a, b = _model_arrays(used), _model_arrays(fresh)
    assert [k for k in a if not np.array_equal(a[k], b[k])] == []
    assert used.pool_slots() == {}
    assert used.ego_pose() == fresh.ego_pose()
    assert _play(used, 449.0) == _play(fresh, 449.0)  # the lead car is close: they touch


def test_controls_held_across_a_reset_are_applied_again() -> None:
    """A step with the controls of the step before applies nothing anew (the actuators hold them); after a
    reset the actuators hold the start's, so the same controls must be applied again."""
    again = start(x_m=300.0, speed_mps=7.5)
    used = World(ROAD, ego_start=start())
    held = Controls(12.0, 0.02)
    drive(used, held, 1.0)
    used.reset(again)
    fresh = World(ROAD, ego_start=again)
    for _ in range(20):
        used.step(held, STEP_S)
        fresh.step(held, STEP_S)
    assert used.ego_pose() == fresh.ego_pose()
    assert fresh.ego_pose().speed_mps > 9.0  # it did speed up from 7.5 m/s toward 12


def test_reset_keeps_a_grown_pool_and_is_a_fresh_world_of_its_size() -> None:
    world = World(ROAD, ego_start=start(), pool_size=2)
    world.mirror([car(f"c{i}", 40.0 + 10 * i) for i in range(3)])
    assert world.pool_size == 4
    generation = world._mj().generation
    again = start(x_m=200.0, heading_rad=0.02)
    world.reset(again)
    assert world.pool_size == 4
    assert world._mj().generation == generation  # the sensors' GL context and caches stay valid
    assert world.pool_slots() == {}
    fresh = World(ROAD, ego_start=again, pool_size=4)
    a, b = _model_arrays(world), _model_arrays(fresh)
    assert [k for k in a if not np.array_equal(a[k], b[k])] == []
    assert _play(world, 215.0) == _play(fresh, 215.0)


def _arrivals(world: World, lead_x_m: float) -> list[bytes]:
    """Cars arrive in the next lane one by one (up to 9 cars at once: a pool of 1 grows to 2, 4, 8, 16) and
    the first of them leaves, while the ego weaves and runs into the lead car (touching it from the 35th
    step to the 45th: the pool grows to 8 in between): every step's qpos, qvel and contacts, as bytes."""
    out = []
    for k in range(90):
        t = k * STEP_S
        others = [car(f"c{i}", lead_x_m - 30.0 + 12.0 * i + 11.0 * t, -1.6) for i in range(min(k // 9, 9))]
        world.mirror([car("lead", lead_x_m + 6.0 * t), *others[k // 45 :]])
        world.step(Controls(12.0, 0.04 * math.sin(k / 6)), STEP_S)
        d = world._data
        out += [d.qpos.tobytes(), d.qvel.tobytes(), repr(world.ego_contacts()).encode()]
    return out


@pytest.mark.parametrize("reused", [False, True])
def test_a_pool_that_grows_drives_as_one_big_enough_from_the_start(reused: bool) -> None:
    """Growing recompiles the scene; the ego's trajectory and contacts are those of a world whose pool
    never had to grow, bit for bit, and so is the model (boxes, dashes, constants MuJoCo derives from
    the start pose). Also on a reset world, whose start pose is not the one it was made at."""
    begin = start(x_m=20.0, speed_mps=12.0, heading_rad=0.013)
    if reused:
        grown = World(ROAD, ego_start=start(x_m=300.0, heading_rad=-0.2), pool_size=1)
        _play(grown, 315.0)  # two cars: the pool grows to 2 at the other start
        grown.reset(begin)
    else:
        grown = World(ROAD, ego_start=begin, pool_size=1)
    big = World(ROAD, ego_start=begin, pool_size=16)
    a, b = _arrivals(grown, 35.0), _arrivals(big, 35.0)
    assert grown.pool_size == 16
    assert a == b
    assert sum(contacts != b"[]" for contacts in a[2::3]) > 10  # the ego touched the lead car
    ma, mb = _model_arrays(grown), _model_arrays(big)
    assert [k for k in ma if not np.array_equal(ma[k], mb[k])] == []


def test_steps_that_skip_the_contact_check_far_from_traffic_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Far from every box a step runs its physics steps in one call (no contact can occur in them): the
    poses and contacts of cars approaching, passing beside and running into the ego are those of a world
    that looks for contacts after every physics step."""
    shortcut = World(ROAD, ego_start=start(x_m=120.0, y_m=-1.6))
    skipped = []
    may_touch = World._may_touch

    def counted(self: World, duration_s: float) -> bool:
        touch = may_touch(self, duration_s)
        skipped.append(not touch)
        return touch

    monkeypatch.setattr(World, "_may_touch", counted)
    fast = _play(shortcut, 135.0)
    monkeypatch.setattr(World, "_may_touch", lambda self, duration_s: True)
    careful = _play(World(ROAD, ego_start=start(x_m=120.0, y_m=-1.6)), 135.0)
    assert fast == careful
    assert len(fast) > 60  # a contact was recorded beside the 60 poses
    assert 0 < sum(skipped) < len(skipped)  # some steps far from the cars, some near


def test_a_world_without_visuals_drives_as_one_with_them_bit_for_bit() -> None:
    """Without its grass and paint, which only the sensors see, the world's one static geom is the asphalt,
    and each step's state and contacts are those of the full world, bit for bit, pool growth included.
    A sensor on it is refused (it would see a road without paint)."""
    plain = World(ROAD, ego_start=start(x_m=20.0, speed_mps=12.0), pool_size=1, visuals=False)
    full = World(ROAD, ego_start=start(x_m=20.0, speed_mps=12.0), pool_size=1)
    static = [int(n) for n in (plain._model.geom_bodyid == 0).nonzero()[0]]
    assert [plain._model.geom(g).name for g in static] == ["road"]
    assert (full._model.geom_bodyid == 0).sum() > 10  # grass, edge lines, dashes
    assert _arrivals(plain, 35.0) == _arrivals(full, 35.0)
    with pytest.raises(RuntimeError, match="without visuals"):
        plain._mj()


def test_mujoco_stage_timers_are_off_and_the_physics_is_the_same_with_them_on() -> None:
    """Importing the world turns MuJoCo's per-stage timers off (the bindings' clock callback): a step
    then leaves their durations at zero and counts on; with the timers on the same drive gives the
    same states and contacts, bit for bit."""
    from ego_sim.world.world import stage_timers

    step_timer = mujoco.mjtTimer.mjTIMER_STEP
    assert stage_timers(False)
    try:
        untimed_world = World(ROAD, ego_start=start(x_m=20.0, speed_mps=12.0), pool_size=1)
        untimed = _arrivals(untimed_world, 35.0)
        timer = untimed_world._data.timer[step_timer]
        assert timer.number > 0
        assert timer.duration == 0.0
        assert stage_timers(True)
        timed_world = World(ROAD, ego_start=start(x_m=20.0, speed_mps=12.0), pool_size=1)
        timed = _arrivals(timed_world, 35.0)
        assert timed_world._data.timer[step_timer].duration > 0.0
    finally:
        stage_timers(False)
    assert timed == untimed
