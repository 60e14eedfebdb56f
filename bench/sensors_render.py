"""Cost of one camera frame and one lidar scan, and where MuJoCo's render time goes under Mesa.

    MUJOCO_GL=egl python bench/sensors_render.py [--frames 40]

Part 1 times the sensors as built: the camera frame split into scene update
(mjv_updateScene), draw (mjr_render), read-back (mjr_readPixels) and noise; the
lidar scan split into the ray cast (mj_multiRay) and the rest. Part 2 renders
the same view after undoing one of the scene's render choices at a time, so
each line shows what that choice saves; it also times mujoco.Renderer on the
same model, and the float Gaussian noise the integer table replaces. Figures
are medians over ``--frames`` frames, with the fastest run beside [ms]; on a
machine shared with other work the minimum is the better estimate.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import mujoco
import numpy as np

from ego_sim.sensors import camera as camera_mod
from ego_sim.sensors.camera import Camera
from ego_sim.sensors.lidar import Lidar
from ego_sim.types import CameraSpec, Controls, EgoPose, LidarSpec, RoadGeometry, VehicleState
from ego_sim.world import World, scene

ROAD = RoadGeometry("road", 0.0, 1000.0, (-4.8, -1.6), 3.2)
EGO = EgoPose(20.0, -4.8, 0.0, 8.0, 0.0, 4.5, 1.8)
CARS = [VehicleState(f"car{i}", 38.0 + 14 * i, -4.8 + 3.2 * (i % 2), 0.0, 6.0, 4.5, 1.8, i % 2) for i in range(5)]


class Ms(float):
    """A median wall time [ms] that also remembers the fastest run (the figure least hurt by other load)."""

    best: float

    def __format__(self, spec: str) -> str:
        return f"{float(self):{spec}} ms (min {self.best:5.2f})"


def median_ms(fn: Callable[[], object], n: int) -> Ms:
    """Median and minimum wall time of ``fn`` [ms] over ``n`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    out = Ms(statistics.median(times) * 1e3)
    out.best = min(times) * 1e3
    return out


def the_world() -> World:
    world = World(ROAD, ego_start=EGO, camera=CameraSpec(), lidar=LidarSpec())
    world.mirror(CARS)
    world.step(Controls(8.0, 0.0), 0.1)
    return world


def as_built(n: int) -> None:
    world = the_world()
    spec = CameraSpec()
    cam = Camera(world, spec, np.random.default_rng(0))
    h, view = cam._handles()
    m, d = h.model, h.data
    parts = {
        "scene update (mjv_updateScene)": lambda: mujoco.mjv_updateScene(
            m, d, view._option, None, view._camera, mujoco.mjtCatBit.mjCAT_ALL, view._scene
        ),
        "draw (mjr_render)": lambda: mujoco.mjr_render(view._rect, view._scene, view._con),
        "read-back (mjr_readPixels)": lambda: mujoco.mjr_readPixels(view._buffer, None, view._rect, view._con),
    }
    # Draw and read-back are timed together too: Mesa may defer drawing until the pixels are read.
    print(f"camera {spec.width_px}x{spec.height_px}, as built:")
    for name, fn in parts.items():
        print(f"  {name:<40} {median_ms(fn, n):7.2f}")

    def draw_and_read() -> None:
        mujoco.mjr_render(view._rect, view._scene, view._con)
        mujoco.mjr_readPixels(view._buffer, None, view._rect, view._con)

    print(f"  {'draw + read-back':<40} {median_ms(draw_and_read, n):7.2f}")

    # What Camera.capture relies on: a flush after mjr_render lets Mesa's threads rasterise while
    # the caller draws the noise; the read-back then waits only for what is left.
    def busy(ms: float) -> None:
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < ms * 1e-3:
            pass

    for flushed in (False, True):
        waits = []
        for _ in range(n):
            mujoco.mjr_render(view._rect, view._scene, view._con)
            if flushed:
                camera_mod._gl().glFlush()
            busy(0.6)
            t0 = time.perf_counter()
            mujoco.mjr_readPixels(view._buffer, None, view._rect, view._con)
            waits.append(time.perf_counter() - t0)
        label = f"read-back 0.6 ms later, {'flushed' if flushed else 'not flushed'}"
        wait = Ms(statistics.median(waits) * 1e3)
        wait.best = min(waits) * 1e3
        print(f"  {label:<40} {wait:7.2f}")
    clean = cam.render()
    table = camera_mod._noise_table(0.05 * 255)
    rng = np.random.default_rng(1)

    def noise_table() -> np.ndarray:
        noisy = np.take(table, rng.integers(0, 1 << 16, size=clean.shape, dtype=np.uint16), mode="wrap")
        noisy += clean
        np.clip(noisy, 0, 255, out=noisy)
        return noisy.astype(np.uint8)

    def noise_float() -> np.ndarray:
        noisy = clean + rng.normal(0.0, 0.05 * 255, size=clean.shape)
        return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)

    print(f"  {'noise (integer inverse-CDF table)':<40} {median_ms(noise_table, n):7.2f}")
    print(f"  {'noise (float normal, for comparison)':<40} {median_ms(noise_float, n):7.2f}")
    frame_ms = median_ms(lambda: cam.capture(0.0), n)
    print(f"  {'Camera.capture (all of it)':<40} {frame_ms:7.2f}")
    topdown_ms = median_ms(lambda: cam.render_topdown(640, 360, 40.0, 80.0), n)
    print(f"  {'Camera.render_topdown 640x360':<40} {topdown_ms:7.2f}")
    cam.close()

    lspec = LidarSpec()
    lidar = Lidar(world, lspec, np.random.default_rng(0))
    dirs = lidar._local.reshape(-1).copy()
    origin = d.xpos[h.ego_body_id] + np.array([0.0, 0.0, lspec.z_m])

    def cast() -> None:
        mujoco.mj_multiRay(
            m, d, origin, dirs, lidar._groups, 1, -1, lidar._geomid, lidar._dist, None, lidar.n_rays, lspec.max_range_m
        )

    scan_ms = median_ms(lambda: lidar.scan(0.0), n)
    print(f"lidar {lspec.channels} channels x {360 / lspec.azimuth_step_deg:.0f} azimuths = {lidar.n_rays} rays:")
    print(f"  {'ray cast (mj_multiRay)':<40} {median_ms(cast, n):7.2f}")
    print(f"  {'Lidar.scan (all of it)':<40} {scan_ms:7.2f}   ({len(lidar.scan(0.0).points_m)} points)")
    for label, a, b in (("median", float(frame_ms), float(scan_ms)), ("fastest", frame_ms.best, scan_ms.best)):
        print(f"frame + scan, {label}: {a + b:.2f} ms per sensor tick = {(a + b) * 10:.0f} ms per simulated s at 10 Hz")


def variant_ms(xml: str, n: int, *, high_level: bool = False) -> Ms:
    """Scene update + draw + read-back of the ego camera's view in a scene compiled from ``xml``."""
    m = mujoco.MjModel.from_xml_string(xml)
    for g in range(m.ngeom):  # the unused pool waits hidden, as World parks it
        if m.geom(g).name.startswith("traffic_"):
            m.geom_group[g] = scene.GROUP_PARKED
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "ego_cam")
    spec = CameraSpec()
    if high_level:
        renderer = mujoco.Renderer(m, spec.height_px, spec.width_px)

        def render() -> None:
            renderer.update_scene(d, camera=cam_id)
            renderer.render()

        ms = median_ms(render, n)
        renderer.close()
        return ms
    gl = camera_mod._gl_context_class()(spec.width_px, spec.height_px)
    gl.make_current()
    con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_50)
    mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
    scn = mujoco.MjvScene(m, maxgeom=m.ngeom + 16)
    opt = mujoco.MjvOption()
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    cam.fixedcamid = cam_id
    rect = mujoco.MjrRect(0, 0, spec.width_px, spec.height_px)
    buf = np.empty((spec.height_px, spec.width_px, 3), dtype=np.uint8)

    def render() -> None:
        mujoco.mjv_updateScene(m, d, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        mujoco.mjr_render(rect, scn, con)
        mujoco.mjr_readPixels(buf, None, rect, con)

    ms = median_ms(render, n)
    con.free()
    gl.free()
    return ms


def variants(n: int) -> None:
    base = scene.scene_xml(
        ROAD, car=scene.CarParams(), ego_x_m=EGO.x_m, ego_y_m=EGO.y_m, ego_heading_rad=0.0, pool_size=24,
        physics_dt_s=0.005, camera=CameraSpec(), lidar=LidarSpec(),
    )  # fmt: skip
    shadows = base.replace('castshadow="false"', 'castshadow="true"').replace('shadowsize="0"', 'shadowsize="4096"')
    skybox = base.replace(
        "<worldbody>",
        '<asset><texture type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.9 0.95 1"'
        ' width="512" height="3072"/></asset><worldbody>',
    )
    lead = (  # MuJoCo's defaults: a 10 x 10 m floor with a 1 m render grid, a shadow-casting light, 4x multisampling
        '<mujoco><visual><global offwidth="320" offheight="240"/></visual><worldbody>'
        '<light pos="0 0 5" dir="0 0 -1"/><geom type="plane" size="10 10 1" rgba=".3 .3 .3 1"/>'
        '<geom type="box" pos="5 0 0.75" size="2.25 0.9 0.75"/>'
        '<camera name="ego_cam" pos="-3 0 1.4" xyaxes="0 -1 0 0.2 0 1" fovy="60"/></worldbody></mujoco>'
    )
    rows = [
        ("as built (offsamples=0, numquads=1, no shadow, coarse planes)", base, False),
        ("+ offsamples=4 (MuJoCo's default)", base.replace('offsamples="0"', 'offsamples="4"'), False),
        ("+ numquads=4 (MuJoCo's default: 4x4 quads a box face)", base.replace('numquads="1"', 'numquads="4"'), False),
        ("+ shadow-casting light, shadowsize=4096", shadows, False),
        ("+ both (multisampling and shadows)", shadows.replace('offsamples="0"', 'offsamples="4"'), False),
        ("+ gradient skybox 512 px", skybox, False),
        ("+ road plane with a 1 m render grid", base.replace('size="560 3.7 560"', 'size="560 3.7 1"'), False),
        ("+ headlight brighter, sun off (lighting cost)", base.replace('diffuse="0.6 0.6 0.6"', 'diffuse="0 0 0"'),
         False),
        ("mujoco.Renderer on the built scene", base, True),
        ("MuJoCo defaults: 10x10 plane, shadow light, 4x MSAA", lead, False),
    ]  # fmt: skip
    variant_ms(base, 10)  # warm-up: the first GL context of a process is slower for a while
    print("render variants (scene update + draw + read-back of the ego camera's view):")
    for label, xml, high in rows:
        if high and os.environ.get("MUJOCO_GL", "").lower() not in ("egl", "osmesa"):
            # mujoco.Renderer picks its GL backend from MUJOCO_GL when mujoco is imported (GLFW when unset).
            print(f"  {label:<56}  skipped: run with MUJOCO_GL=egl")
            continue
        print(f"  {label:<56} {variant_ms(xml, n, high_level=high):7.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames (and scans) per figure")
    ap.add_argument("--no-variants", action="store_true", help="skip part 2")
    args = ap.parse_args()
    print(f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset: egl)')}, mujoco {mujoco.__version__}")
    as_built(args.frames)
    if not args.no_variants:
        variants(args.frames)


if __name__ == "__main__":
    main()
