"""Camera and lidar with real MuJoCo rendering (EGL) and ray casting."""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from ego_sim.errors import UserError
from ego_sim.observe_sensors import SensorObserver
from ego_sim.sensors.camera import Camera
from ego_sim.sensors.lidar import Lidar
from ego_sim.types import CameraSpec, Controls, EgoPose, LidarSpec, RoadGeometry, VehicleState
from ego_sim.world import World
from ego_sim.world.scene import MARKING_HEIGHT_M

ROAD = RoadGeometry("road", 0.0, 1000.0, (-4.8, -1.6), 3.2)
EGO_START = EgoPose(20.0, -4.8, 0.0, 0.0, 0.0, 4.5, 1.8)


def car(vid: str, x_m: float, y_m: float = -4.8) -> VehicleState:
    return VehicleState(vid, x_m, y_m, 0.0, 0.0, 4.5, 1.8, 0)


@pytest.fixture(scope="module")
def world() -> World:
    w = World(ROAD, ego_start=EGO_START)
    w.step(Controls(0.0, 0.0), 0.5)  # settle on the tyres
    return w


@pytest.fixture(scope="module")
def camera(world: World) -> Iterator[Camera]:
    cam = Camera(world, CameraSpec(), np.random.default_rng(1))
    yield cam
    cam.close()


def project(spec: CameraSpec, x_m: float, y_m: float, z_m: float) -> tuple[float, float]:
    """Ideal pinhole projection of an ego-frame point to (u, v) [px] (see ego_sim.sensors.camera)."""
    p = spec.pitch_down_rad
    rel = np.array([x_m - spec.x_m, y_m, z_m - spec.z_m])
    forward = np.array([math.cos(p), 0.0, -math.sin(p)])
    right = np.array([0.0, -1.0, 0.0])
    down = np.array([-math.sin(p), 0.0, -math.cos(p)])
    f = (spec.height_px / 2) / math.tan(math.radians(spec.fovy_deg) / 2)
    depth = rel @ forward
    return spec.width_px / 2 + f * (rel @ right) / depth, spec.height_px / 2 + f * (rel @ down) / depth


# ---------------------------------------------------------------------------------------- camera


@pytest.mark.parametrize("spec", [CameraSpec(), CameraSpec(width_px=160, height_px=96, fovy_deg=45.0)])
def test_frame_has_the_spec_shape_and_dtype(world: World, spec: CameraSpec) -> None:
    with Camera(world, spec, np.random.default_rng(0)) as cam:
        frame = cam.capture(1.25)
    assert frame.time_s == 1.25
    assert frame.image.shape == (spec.height_px, spec.width_px, 3)
    assert frame.image.dtype == np.uint8


def test_noise_is_zero_mean_with_five_percent_std(camera: Camera) -> None:
    clean = camera.render().astype(np.int16)
    noisy = camera.capture(0.0).image.astype(np.int16)
    # Asphalt and grass: far from 0 and 255, so clipping does not bias the noise.
    flat = (clean > 40) & (clean < 215)
    noise = (noisy - clean)[flat]
    assert noise.size > 50_000
    assert noise.mean() == pytest.approx(0.0, abs=0.15)
    assert noise.std() == pytest.approx(0.05 * 255, rel=0.02)


def test_noise_codes_are_the_streams_16_bit_uniforms(camera: Camera) -> None:
    """The noise is the inverse-CDF table at 16-bit codes that are exactly what the stream's
    integers(0, 2**16, uint16) draws (the camera reads them off its raw words, at half the cost)."""
    from ego_sim.sensors.camera import _noise_table

    clean = camera.render().astype(np.int16)
    with Camera(camera.world, CameraSpec(), np.random.default_rng(77)) as cam:
        noisy = cam.capture(0.0).image
    codes = np.random.default_rng(77).integers(0, 1 << 16, size=clean.shape, dtype=np.uint16)
    expected = np.clip(clean + _noise_table(0.05 * 255)[codes], 0, 255)
    assert np.array_equal(noisy, expected)


OTHER_CAMERA = CameraSpec(width_px=400, height_px=200, fovy_deg=45.0, x_m=1.2, z_m=1.25, pitch_down_rad=0.12)


@pytest.mark.parametrize("spec", [CameraSpec(), OTHER_CAMERA], ids=["default", "other"])
def test_lane_markings_appear_where_the_pinhole_model_puts_them(world: World, spec: CameraSpec) -> None:
    with Camera(world, spec, np.random.default_rng(0)) as camera:
        image = camera.render()
    pose = world.ego_pose()
    checked = 0
    # The solid edge lines (right edge of lane 0, left edge of lane 1) in the ego frame. A straight
    # road line projects to a straight image line; compare it with the paint on rows across the image.
    for border_y_m in (ROAD.right_edge_y_m - pose.y_m, ROAD.left_edge_y_m - pose.y_m):
        (u0, v0), (u1, v1) = (project(spec, ahead_m, border_y_m, MARKING_HEIGHT_M) for ahead_m in (5.0, 40.0))
        for row_index in range(int(v1) + 2, spec.height_px, 7):
            v = row_index + 0.5  # the row's centre
            u = u0 + (u1 - u0) * (v - v0) / (v1 - v0)
            if not 4 <= u < spec.width_px - 4:
                continue
            white = np.flatnonzero(image[row_index].astype(int).sum(axis=1) > 3 * 200)
            near = white[np.abs(white + 0.5 - u) < 8]
            assert near.size, f"paint on row {row_index} is at {white}, the model says column {u:.1f}"
            assert near.mean() + 0.5 == pytest.approx(u, abs=0.75)
            checked += 1
    assert checked >= 10


def test_horizon_of_the_pinhole_model(camera: Camera) -> None:
    image = camera.render().astype(int)
    # The road's far end is cut by the far clip plane at 500 m depth, 0.6 px below the horizon
    # row height/2 - f tan(pitch) of the pinhole model.
    v_horizon = camera.spec.height_px / 2 - camera.focal_px * math.tan(camera.spec.pitch_down_rad)
    lit = np.flatnonzero(image[:, camera.spec.width_px // 2].sum(axis=1) > 0)
    assert lit.min() == pytest.approx(v_horizon + 0.6, abs=1.0)


def test_a_mirrored_car_shows_in_the_frame(world: World, camera: Camera) -> None:
    before = camera.render()
    world.mirror([car("lead", 35.0)])
    try:
        after = camera.render()
    finally:
        world.mirror([])
    u, v = project(camera.spec, 15.0 - 2.25, 0.0, 0.75)  # the centre of the lead car's rear face
    blue = after[int(v), int(u)]
    assert blue[2] > blue[0] + 60
    assert not np.array_equal(before[int(v), int(u)], blue)


def test_same_seed_same_frames(world: World) -> None:
    frames = []
    for _ in range(2):
        with Camera(world, CameraSpec(), np.random.default_rng(42)) as cam:
            frames.append([cam.capture(0.1 * i).image for i in range(2)])
    assert np.array_equal(frames[0][0], frames[1][0])
    assert np.array_equal(frames[0][1], frames[1][1])
    assert not np.array_equal(frames[0][0], frames[0][1])


def test_topdown_view_shows_the_ego_car(camera: Camera) -> None:
    image = camera.render_topdown(400, 200, center_x_m=20.0, span_m=40.0)
    assert image.shape == (200, 400, 3)
    # ego at x = 20 m (image centre column), y = -4.8 m: 1.6 m right of the road centre -> 16 px below the middle
    px = image[100 + 16, 200]
    assert px[0] > 150
    assert px[1] < 80


def test_camera_keeps_working_after_the_pool_grows() -> None:
    world = World(ROAD, ego_start=EGO_START, pool_size=1)
    with Camera(world, CameraSpec(), np.random.default_rng(0)) as cam:
        cam.capture(0.0)
        world.mirror([car("a", 35.0), car("b", 60.0, -1.6)])
        assert world.pool_size == 2
        frame = cam.render()
    u, v = project(cam.spec, 15.0 - 2.25, 0.0, 0.75)
    assert frame[int(v), int(u)][2] > frame[int(v), int(u)][0] + 60


def test_no_gl_backend_is_one_clear_user_error(world: World, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "disable")
    with pytest.raises(UserError) as info:
        Camera(world, CameraSpec(), np.random.default_rng(0))
    text = info.value.one_line()
    assert "MUJOCO_GL=egl" in text
    assert "libegl1" in text
    assert "\n" not in text


def test_broken_egl_is_one_clear_user_error() -> None:
    # PyOpenGL pinned to another platform makes MuJoCo's EGL backend fail to import.
    code = (
        "import numpy as np\n"
        "from ego_sim.errors import UserError\n"
        "from ego_sim.sensors.camera import Camera\n"
        "from ego_sim.types import CameraSpec, EgoPose, RoadGeometry\n"
        "from ego_sim.world import World\n"
        "w = World(RoadGeometry('r', 0.0, 100.0, (-1.6,), 3.2), ego_start=EgoPose(5, -1.6, 0, 0, 0, 4.5, 1.8))\n"
        "try:\n"
        "    Camera(w, CameraSpec(), np.random.default_rng(0))\n"
        "except UserError as e:\n"
        "    print(e.one_line())\n"
    )
    env = {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "osmesa", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    line = out.stdout.strip()
    assert line.startswith("camera: cannot")
    assert "MUJOCO_GL=egl" in line


# ----------------------------------------------------------------------------------------- lidar


def test_lidar_pattern_and_frame(world: World) -> None:
    spec = LidarSpec()
    scan = Lidar(world, spec, np.random.default_rng(0)).scan(2.5)
    assert scan.time_s == 2.5
    assert scan.points_m.dtype == np.float64
    assert scan.points_m.ndim == 2
    assert scan.points_m.shape[1] == 3
    assert 0 < len(scan.points_m) <= spec.channels * 360
    assert np.isfinite(scan.points_m).all()
    ranges = np.linalg.norm(scan.points_m - [0.0, 0.0, spec.z_m], axis=1)
    assert ranges.max() <= spec.max_range_m + 5 * spec.noise_std_m


def test_noiseless_lidar_hits_a_box_at_its_known_distance(world: World) -> None:
    world.mirror([car("lead", 35.0)])  # 15 m ahead of the ego's centre: rear face at 12.75 m
    try:
        points = Lidar(world, LidarSpec(noise_std_m=0.0), np.random.default_rng(0)).scan(0.0).points_m
    finally:
        world.mirror([])
    on_car = points[(points[:, 2] > 0.05) & (points[:, 0] > 5.0) & (np.abs(points[:, 1]) < 0.9)]
    assert len(on_car) > 20
    assert on_car[:, 0] == pytest.approx(12.75, abs=1e-3)
    ground = points[points[:, 2] < 0.05]
    assert np.abs(ground[:, 2]).max() < 1e-6  # the road plane: to the lidar, paint lies flush on it
    # the paper's self points: rays from the roof mount hit the ego's own chassis
    own = points[(np.abs(points[:, 0]) < 2.3) & (np.abs(points[:, 1]) < 0.95) & (points[:, 2] > 0.05)]
    assert len(own) > 0


def test_lidar_range_noise_is_a_tenth_of_a_metre(world: World) -> None:
    world.mirror([car("lead", 35.0)])
    try:
        lidar = Lidar(world, LidarSpec(), np.random.default_rng(3))
        xs = np.concatenate(
            [
                p[(p[:, 2] > 0.05) & (p[:, 0] > 5.0) & (np.abs(p[:, 1]) < 0.9), 0]
                for p in (lidar.scan(0.1 * i).points_m for i in range(20))
            ]
        )
    finally:
        world.mirror([])
    # The face's rays are within 25 deg of the x axis, so x carries most of the range noise.
    assert xs.mean() == pytest.approx(12.75, abs=0.02)
    assert 0.085 < xs.std() < 0.105


def test_lidar_noise_is_the_streams_normals_one_per_ray(world: World) -> None:
    """Each returned range gets std * z, z the stream's standard normals in ray order (one per ray,
    hit or not): the same seed gives the same draws whether or not the scan reuses a buffer."""
    world.mirror([car("lead", 35.0)])
    try:
        clean = Lidar(world, LidarSpec(noise_std_m=0.0), np.random.default_rng(3))
        noisy = Lidar(world, LidarSpec(), np.random.default_rng(3))
        for _ in range(2):  # the second scan draws the stream's next 5,760 normals
            a, b = clean.scan(0.0).points_m, noisy.scan(0.0).points_m
        hit = (clean._geomid >= 0) & (clean._dist <= clean.spec.max_range_m)
    finally:
        world.mirror([])
    z = np.random.default_rng(3).standard_normal(2 * clean.n_rays)[clean.n_rays :]
    origin = np.array([0.0, 0.0, world._mj().data.site_xpos[world._mj().lidar_site_id][2]])
    ranges = np.linalg.norm(b - origin, axis=1) - np.linalg.norm(a - origin, axis=1)
    assert ranges == pytest.approx(0.1 * z[hit], abs=1e-6)


def test_lidar_points_are_in_the_ego_frame_when_the_ego_turns() -> None:
    world = World(ROAD, ego_start=EgoPose(20.0, -4.8, 0.5, 0.0, 0.0, 4.5, 1.8))
    world.step(Controls(0.0, 0.0), 0.3)
    heading = world.ego_pose().heading_rad
    ahead = 15.0
    world.mirror(
        [
            VehicleState(
                "x", 20.0 + ahead * math.cos(heading), -4.8 + ahead * math.sin(heading), heading, 0.0, 4.5, 1.8, 0
            )
        ]
    )
    points = Lidar(world, LidarSpec(noise_std_m=0.0), np.random.default_rng(0)).scan(0.0).points_m
    face = points[(points[:, 2] > 0.05) & (points[:, 0] > 5.0) & (np.abs(points[:, 1]) < 0.85)]
    assert face[:, 0] == pytest.approx(ahead - 2.25, abs=0.01)


@pytest.mark.parametrize(
    "spec",
    [
        LidarSpec(channels=1, elevation_min_deg=-10.0, elevation_max_deg=-10.0),
        LidarSpec(channels=32, azimuth_step_deg=2.0, max_range_m=30.0, z_m=1.7),
        LidarSpec(azimuth_step_deg=0.5, noise_std_m=0.0),
    ],
    ids=["one-channel", "32-channels", "half-degree"],
)
def test_lidar_contract_over_patterns(world: World, spec: LidarSpec) -> None:
    lidar = Lidar(world, spec, np.random.default_rng(0))
    n_az = round(360 / spec.azimuth_step_deg)
    assert lidar.n_rays == spec.channels * n_az
    points = lidar.scan(0.0).points_m
    assert points.dtype == np.float64
    assert points.shape[1] == 3
    assert 0 < len(points) <= lidar.n_rays
    ranges = np.linalg.norm(points - [0.0, 0.0, spec.z_m], axis=1)
    assert ranges.max() <= spec.max_range_m + 6 * spec.noise_std_m + 1e-9


@pytest.mark.parametrize("heading_rad", [0.0, 0.35, -2.0])
def test_culled_scan_equals_casting_every_ray(heading_rad: float) -> None:
    """Only the rays that can end off the ground go to mj_multiRay; the scan is the same, bit for bit."""
    world = World(ROAD, ego_start=EgoPose(60.0, -4.8, heading_rad, 6.0, 0.0, 4.5, 1.8))
    around = [  # touching the ego's side, ahead, behind, across, beyond the range, a turned one
        VehicleState("side", 60.5, -2.7, 0.0, 5.0, 4.5, 1.8, 1),
        VehicleState("ahead", 72.0, -4.8, 0.0, 5.0, 4.5, 1.8, 0),
        VehicleState("behind", 45.0, -1.6, 0.0, 5.0, 12.0, 2.5, 1),
        VehicleState("far", 150.0, -4.8, 0.0, 5.0, 4.5, 1.8, 0),
        VehicleState("turned", 66.0, 1.0, 0.9, 5.0, 4.5, 1.8, 1),
    ]
    culled = Lidar(world, LidarSpec(), np.random.default_rng(4))
    full = Lidar(world, LidarSpec(), np.random.default_rng(4), cull=False)
    for k in range(12):
        world.mirror(around[: 1 + k % len(around)])
        world.step(Controls(6.0, 0.3 * math.sin(k)), 0.1)  # steering rolls and pitches the chassis a little
        a, b = culled.scan(0.1 * k).points_m, full.scan(0.1 * k).points_m
        assert np.array_equal(a, b)
        assert len(a) > 1000


def test_same_seed_same_scans(world: World) -> None:
    a = Lidar(world, LidarSpec(), np.random.default_rng(9)).scan(0.0).points_m
    b = Lidar(world, LidarSpec(), np.random.default_rng(9)).scan(0.0).points_m
    c = Lidar(world, LidarSpec(), np.random.default_rng(10)).scan(0.0).points_m
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize(
    "spec", [LidarSpec(channels=0), LidarSpec(noise_std_m=-0.1), LidarSpec(elevation_min_deg=5, elevation_max_deg=-5)]
)
def test_bad_lidar_spec_is_a_user_error(world: World, spec: LidarSpec) -> None:
    with pytest.raises(UserError, match="lidar"):
        Lidar(world, spec, np.random.default_rng(0))


@pytest.mark.parametrize("spec", [CameraSpec(width_px=0), CameraSpec(fovy_deg=180.0), CameraSpec(noise_std_frac=-1)])
def test_bad_camera_spec_is_a_user_error(world: World, spec: CameraSpec) -> None:
    with pytest.raises(UserError, match="camera"):
        Camera(world, spec, np.random.default_rng(0))


# ------------------------------------------------------------------------------- reuse


def _observe_run(world: World, observer: SensorObserver, x0_m: float, steps: int, crowd: int = 0) -> list[bytes]:
    """Mirror two cars (and ``crowd`` more arriving ahead in the left lane, one every 5 steps), observe,
    step: every frame, scan, lane estimate and track list, as bytes."""
    out = []
    for k in range(steps):
        t = 0.05 * k
        cars = [
            VehicleState("lead", x0_m + 16.0 + 5.0 * t, -4.8, 0.0, 5.0, 4.5, 1.8, 0),
            VehicleState("left", x0_m - 6.0 + 9.0 * t, -1.6, 0.0, 9.0, 4.5, 1.8, 1),
            *[
                VehicleState(f"c{i}", x0_m + 25.0 + 9.0 * i + 7.0 * t, -1.6, 0.0, 7.0, 4.5, 1.8, 1)
                for i in range(min(k // 5, crowd))
            ],
        ]
        world.mirror(cars)
        obs = observer.observe(t, world.ego_pose(), cars)
        if obs.lanes_new:
            assert observer.last_frame is not None
            out += [observer.last_frame.image.tobytes(), repr(obs.lane_estimate).encode()]
        if obs.cars_new:
            assert observer.last_scan is not None
            out += [observer.last_scan.points_m.tobytes(), repr(obs.tracks).encode()]
        world.step(Controls(8.0, 0.02), 0.05)
    return out


def test_reset_world_and_restarted_observer_see_what_new_ones_see() -> None:
    """A campaign worker's next episode on the same world and GL context: the same observations, bit for bit."""
    cam, lid = CameraSpec(), LidarSpec()
    again = EgoPose(300.0, -4.8, 0.0, 8.0, 0.0, 4.5, 1.8)
    world = World(ROAD, ego_start=EgoPose(80.0, -1.6, 0.0, 6.0, 0.0, 4.5, 1.8), camera=cam, lidar=lid)
    observer = SensorObserver(world, cam, lid, seed=1)
    try:
        _observe_run(world, observer, 80.0, 30)
        world.reset(again)
        observer.restart(seed=2)
        reused = _observe_run(world, observer, 300.0, 30)
    finally:
        observer.close()
    world = World(ROAD, ego_start=again, camera=cam, lidar=lid)
    observer = SensorObserver(world, cam, lid, seed=2)
    try:
        fresh = _observe_run(world, observer, 300.0, 30)
    finally:
        observer.close()
    assert len(fresh) == 4 * 15
    assert reused == fresh


def test_sensors_on_a_pool_that_grows_see_what_they_see_on_one_big_enough() -> None:
    """Growing the pool recompiles the model under the camera's render context and the lidar's caches:
    they rebuild on the new one and see what they would have seen, bit for bit."""
    cam, lid = CameraSpec(), LidarSpec()
    start = EgoPose(80.0, -4.8, 0.0, 8.0, 0.0, 4.5, 1.8)
    seen = {}
    for pool_size in (1, 8):
        world = World(ROAD, ego_start=start, camera=cam, lidar=lid, pool_size=pool_size)
        observer = SensorObserver(world, cam, lid, seed=3)
        try:
            seen[pool_size] = _observe_run(world, observer, 80.0, 30, crowd=5)
        finally:
            observer.close()
        assert world.pool_size == 8  # a pool of 1 grew at steps 0, 5 and 15, between frames
    assert seen[1] == seen[8]
