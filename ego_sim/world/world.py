"""The MuJoCo world: the ego car as a physical multibody, and SUMO's cars mirrored as a pool of boxes.

Only this module and the two sensor modules touch ``mujoco``; everything that
leaves :class:`World` is a plain record from :mod:`ego_sim.types`.

The ego car (see :class:`~ego_sim.world.scene.CarParams`) is a chassis on a
free joint, two steered front wheels (steering hinge + spin hinge, position
servos) and two driven rear wheels (spin hinge, speed servos). The tyres are
spheres on the road plane with Coulomb friction; nothing kinematic moves it.
The paper's controls (v, delta) become:

* steering: Ackermann angles for the left and right front wheel from the
  bicycle angle delta, ``tan(delta_l,r) = L tan(delta) / (L -+ (t/2) tan(delta))``;
* speed: each rear wheel's servo tracks the wheel speed that rolls the rear
  axle's centre at v on the kinematic turn of radius ``L / tan(delta)``
  (an electronic differential); each front wheel has a brake that engages
  when the wheel spins faster than its own kinematic rolling speed. The rear
  axle's forward speed is the chassis' forward speed (a rigid body's velocity
  along its own axis is the same at every point of the axis).

Measured on this car (``tests/test_world.py``): at 10 m/s it runs 0.14 % slow
(tyre creep and wheel-bearing drag against the servo gain); with delta = 0.05
rad its yaw rate is within 0.2 % of the kinematic bicycle's v tan(delta) / L;
it accelerates at 3.3 m/s^2 and brakes at about 6 m/s^2; the tyres sink
0.2 mm into MuJoCo's soft contact. There is no suspension: roll and pitch stay
around a milliradian or below in ordinary driving on the flat road.

Physics step: 0.005 s by default. Against a 0.001 s reference over 10 s of
weaving and braking the trajectory differs by 0.5 cm at 0.002 s, 2 cm at
0.005 s and 4.7 cm at 0.01 s (the largest step allowed).
"""

from __future__ import annotations

import functools
import heapq
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ego_sim.errors import EpisodeError, UserError

try:
    import mujoco
except (ImportError, AttributeError, OSError) as _exc:
    # ``import mujoco`` loads the GL backend MUJOCO_GL names; PyOpenGL reports a missing
    # library as any of these exceptions.
    raise UserError(
        f"cannot import MuJoCo with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} ({type(_exc).__name__}: {_exc})",
        hint="set MUJOCO_GL=egl (headless) and install EGL with Mesa: apt-get install libegl1 libgl1-mesa-dri",
    ) from None
from ego_sim.types import CameraSpec, Contact, Controls, EgoPose, LidarSpec, RoadGeometry, VehicleState
from ego_sim.world import scene
from ego_sim.world.scene import CarParams


def stage_timers(on: bool) -> bool:
    """Switch MuJoCo's per-stage timers (``MjData.timer[...].duration``) on or off, for every model in the process.

    MuJoCo times each stage of ``mj_step`` through the global callback ``mjcb_time`` and skips
    the timing when it is NULL, the C library's default. The Python bindings install a timer of
    their own there (clock_gettime, 38 calls per physics step here) when ``mujoco.set_mjcb_time``
    has set no other: on this car's world they cost 1.0-1.4 us of a 6.6-7.8 us physics step
    (``bench/world_step.py``). Nothing here reads those durations, so importing this module turns
    them off; the counts (``.number``) go on. ``stage_timers(True)`` gives the bindings' timer back
    (``bench/world_step.py`` prints MuJoCo's stages from it). A timer of the user's own
    (``mujoco.set_mjcb_time(f)``) is left alone. Returns whether the switch took: False for such a
    timer, or where the library's global cannot be reached (then the bindings' timer stays on).
    """
    if mujoco.get_mjcb_time() is not None:
        return False
    if on:
        mujoco.set_mjcb_time(None)
        return True
    import ctypes

    try:
        # mujoco's extensions link the library beside them; RTLD_NOLOAD: that copy or none.
        here = os.path.dirname(mujoco.__file__)
        (name,) = (n for n in os.listdir(here) if n.startswith("libmujoco.so."))
        lib = ctypes.CDLL(os.path.join(here, name), mode=os.RTLD_NOLOAD)
        ctypes.c_void_p.in_dll(lib, "mjcb_time").value = None
    except (ValueError, OSError, AttributeError):
        return False
    return True


stage_timers(False)

_MIN_DT_S = 1e-4
_MAX_DT_S = 0.01  # MuJoCo's default contact time constant is 0.02 s; stability needs dt <= half of it
_REACH_ACCEL_MPS2 = 50.0
"""More than the ego can accelerate by in any direction outside a crash (it brakes at about 6 m/s^2) [m/s^2]."""
_REACH_YAW_RATE_MARGIN_RADPS = 2.0
"""More than its yaw rate can gain within one step [rad/s]."""
_REACH_MIN_UP = 0.99
"""The chassis' tilt (cosine) past which the footprint test is not trusted (it stays within milliradians)."""
_REACH_MARGIN_M = 0.25
"""Room for the chassis' roll, pitch and rounding around its bounding sphere [m]."""


def _same(a: float, b: float) -> bool:
    """Whether two floats are the same number, the sign of a zero included."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


@functools.lru_cache(maxsize=64)
def _compiled_quat(heading_text: str) -> tuple[float, float, float, float]:
    """The body quaternion MuJoCo's compiler makes of ``euler="0 0 <heading_text>"`` (radians)."""
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><compiler angle="radian"/><worldbody>'
        f'<body euler="0 0 {heading_text}"><freejoint/><geom size="1"/></body></worldbody></mujoco>'
    )
    w, x, y, z = m.body_quat[1].tolist()
    return w, x, y, z


def _compiled_pose(start: EgoPose) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """The ego body's position and quaternion as compiled from the scene's text for ``start``."""
    x, y, heading = scene.ego_pose_text(start.x_m, start.y_m, start.heading_rad)
    return (float(x), float(y), 0.0), _compiled_quat(heading)


@dataclass(frozen=True, slots=True)
class MjHandles:
    """The MuJoCo objects behind a :class:`World`, for the sensor modules only.

    ``generation`` changes whenever the world recompiles its model (the pool grew);
    anything built on ``model`` (a render context) must then be rebuilt.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    generation: int
    ego_body_id: int
    ego_camera_id: int
    topdown_camera_id: int
    lidar_site_id: int


class World:
    """The MuJoCo scene of one episode.

    Args:
        road: the straight road from the SUMO net.
        ego_start: the ego's initial pose (x_m, y_m, heading_rad and speed_mps are used).
        pool_size: traffic bodies compiled into the scene. When more cars are mirrored at
            once the pool doubles (the model is recompiled and the ego's state carried over).
        physics_dt_s: MuJoCo's physics step [s]; every :meth:`step` runs several of them.
            0.005 s is stable and accurate for this car (see the module docstring) and costs
            about 0.15 ms per 0.05 s of simulated time (``bench/world_step.py``).
        camera: mounts the ego camera ``ego_cam`` with this spec (a :class:`~ego_sim.sensors.camera.Camera`
            re-mounts it from its own spec anyway).
        lidar: mounts the lidar site at ``lidar.z_m``.
        car: the ego car's physical parameters.
        visuals: build the grass and the lane paint, which only the sensors see (a camera, the lidar).
            Without them the road is its asphalt plane and a sensor on the world is refused; the
            physics is the same bits (the paint and grass are static and touch nothing) at about
            0.5 us (5 %) less per physics step, which computes the pose of every geom of the scene
            and looks at every static one in its broad phase.
    """

    def __init__(
        self,
        road: RoadGeometry,
        *,
        ego_start: EgoPose,
        pool_size: int = 4,
        physics_dt_s: float = 0.005,
        camera: CameraSpec | None = None,
        lidar: LidarSpec | None = None,
        car: CarParams | None = None,
        visuals: bool = True,
    ) -> None:
        if not _MIN_DT_S <= physics_dt_s <= _MAX_DT_S:
            raise UserError(
                f"physics step {physics_dt_s} s is out of range",
                where="World(physics_dt_s=...)",
                hint=f"use a step between {_MIN_DT_S} and {_MAX_DT_S} s",
            )
        if pool_size < 1:
            raise UserError(f"pool size {pool_size} must be at least 1", where="World(pool_size=...)")
        self.road = road
        self.car = car or CarParams()
        self.physics_dt_s = float(physics_dt_s)
        self._camera_spec = camera
        self._lidar_spec = lidar
        self.visuals = visuals
        self._generation = 0
        self._slot_of: dict[str, int] = {}
        self._id_of: dict[int, str] = {}
        self._free: list[int] = []
        self._contacts: dict[str, Contact] = {}
        self._target_time_s = 0.0
        self._start = ego_start
        self._build(pool_size, ego_start)
        self._empty_pool(ego_start)
        self._set_initial_state(ego_start)

    def reset(self, ego_start: EgoPose) -> None:
        """Start over with the ego at ``ego_start``, the pool empty: the state, model and data a
        fresh ``World`` with these settings would have, bit for bit, without compiling the scene
        again (about 3 ms), so what the sensors built on the model (a camera's GL render context,
        its uploaded meshes) stays valid. For a campaign worker's next episode on the same road.

        MuJoCo derives a few constants from the initial pose when it compiles (the inertia at
        ``qpos0`` the solver scales by, in the last bits of a double): they are derived again
        here from the initial pose the compiler would have written, with ``mj_setConst`` and,
        for the mean inertia, the compiler's own sum.
        A world whose pool grew keeps its size (a fresh world of that size is the same bit for bit:
        the parked bodies change nothing in the ego's physics), so a later episode with as many cars
        need not grow it again, and the sensors keep what they built on it.
        """
        self._start = ego_start
        m, d = self._model, self._data
        pos, quat = _compiled_pose(ego_start)
        m.body_pos[self._ego_body] = pos
        m.body_quat[self._ego_body] = quat
        for qpos in (m.qpos0, m.qpos_spring):
            qpos[0:3] = pos
            qpos[3:7] = quat
        g = self._pool_geom
        m.geom_size[g], m.geom_aabb[g], m.geom_rbound[g] = self._pool_compiled
        mujoco.mj_resetData(m, d)
        mujoco.mj_setConst(m, d)
        mujoco.mj_resetData(m, d)
        # The compiler's mean inertia (which mj_setConst leaves alone): the mean of M's diagonal at
        # qpos0, summed in dof order.
        mujoco.mj_forward(m, d)
        total = 0.0
        for i in range(m.nv):
            total += float(d.M[m.M_rowadr[i] + m.M_rownnz[i] - 1])
        m.stat.meaninertia = total / m.nv
        mujoco.mj_resetData(m, d)
        self._empty_pool(ego_start)
        self._set_initial_state(ego_start)

    # ------------------------------------------------------------------ build

    def _build(self, pool_size: int, ego_start: EgoPose) -> None:
        xml = scene.scene_xml(
            self.road,
            car=self.car,
            ego_x_m=ego_start.x_m,
            ego_y_m=ego_start.y_m,
            ego_heading_rad=ego_start.heading_rad,
            pool_size=pool_size,
            physics_dt_s=self.physics_dt_s,
            camera=self._camera_spec,
            lidar=self._lidar_spec,
            visuals=self.visuals,
        )
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        self._model, self._data = m, d
        self.pool_size = pool_size

        def gid(name: str) -> int:
            return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name))

        self._ego_body = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ego"))
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "ego_root")
        if m.jnt_qposadr[root] != 0 or m.jnt_dofadr[root] != 0:
            raise RuntimeError("the ego's free joint must come first in qpos and qvel")
        self._chassis_geom = gid("ego_chassis")
        # The chassis box's half length and width and half diagonal of its footprint [m] (centred on the body's z axis).
        chx, chy = (float(v) for v in m.geom_size[self._chassis_geom, 0:2])
        if np.hypot(*m.geom_pos[self._chassis_geom, 0:2]) > 0:
            raise RuntimeError("the chassis geom must sit on the ego body's vertical axis")
        self._chassis_half = (chx, chy, math.hypot(chx, chy))
        self._ego_cam = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "ego_cam"))
        self._topdown_cam = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "topdown"))
        self._lidar_site = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "lidar"))
        self._hits = d.sensordata[0:1]  # the "ego_hits" contact sensor
        self._pool_geom = np.array([gid(f"traffic_{i}") for i in range(pool_size)], dtype=np.int64)
        self._pool_body = m.geom_bodyid[self._pool_geom].astype(np.int64)
        self._pool_mocap = m.body_mocapid[self._pool_body].astype(np.int64)
        # geom id -> pool slot (-1: not a traffic geom), for reading contacts.
        self._slot_of_geom = np.full(m.ngeom, -1, dtype=np.int64)
        self._slot_of_geom[self._pool_geom] = np.arange(pool_size)
        self._mocap_pos = d.mocap_pos
        self._qpos = d.qpos  # the free joint's qpos[0:7] and qvel[0:6] come first: the ego is the first body
        self._qvel = d.qvel
        self._mocap_quat = d.mocap_quat
        g = self._pool_geom
        self._pool_compiled: tuple[np.ndarray, np.ndarray, np.ndarray] = (
            m.geom_size[g].copy(),
            m.geom_aabb[g].copy(),
            m.geom_rbound[g].copy(),
        )
        dashed = self.road.n_lanes - 1 if self.visuals else 0
        self._dash_geom = np.array(
            [[gid(f"dash_{k}_{i}") for i in range(scene.DASH_SLOTS)] for k in range(dashed)], dtype=np.int64
        ).reshape(-1, scene.DASH_SLOTS)
        self._dirty = True

    def _empty_pool(self, ego_start: EgoPose) -> None:
        """No car mirrored, every pool body parked, the dashes around the ego at ``ego_start``."""
        self._slot_of, self._id_of, self._contacts = {}, {}, {}
        # Each mirrored box's centre x, y and half extents along x and y of its footprint [m].
        self._boxes_xyr: list[tuple[float, float, float, float]] = []
        self._forget_mirrored()
        self._size_lw_list = [(0.0, 0.0)] * self.pool_size  # each slot's box now [m]
        self._free = list(range(self.pool_size))
        heapq.heapify(self._free)
        for slot in range(self.pool_size):
            self._park(slot)
        self._dash_first = -1
        self._place_dashes(ego_start.x_m)
        self._dirty = True

    def _forget_mirrored(self) -> None:
        """No car mirrored yet (a new pool): the next :meth:`mirror` assigns every slot."""
        self._mirrored_ids: tuple[str, ...] = ()  # the ids the last mirror showed, in its order,
        self._mirrored_slots: tuple[int, ...] = ()  # their pool slots,
        self._mirrored_mocap: slice | np.ndarray = slice(0, 0)  # and their mocap indices
        self._new_slots: list[int] = []  # slots taken since the last mirror wrote, to switch on

    def _place_dashes(self, ego_x_m: float) -> None:
        """Move the window of dashes (see ``scene.DASH_AHEAD_M``) to the ego at ``ego_x_m`` [m]."""
        road = self.road
        first = max(0, math.floor((ego_x_m - road.x_start_m - scene.DASH_BEHIND_M) / scene.DASH_PERIOD_M))
        if first == self._dash_first or self._dash_geom.size == 0:
            return
        self._dash_first = first
        xs = road.x_start_m + (first + np.arange(scene.DASH_SLOTS)) * scene.DASH_PERIOD_M
        xe = np.minimum(xs + scene.DASH_LENGTH_M, road.x_end_m)
        shown = xe > xs  # past the edge's end there is no paint: those slots wait under the road
        hx = np.where(shown, (xe - xs) / 2, scene.DASH_LENGTH_M / 2)
        drawn = shown & (xe >= ego_x_m - scene.DASH_DRAWN_BEHIND_M)  # the ego only moves on: they stay behind
        m = self._model
        for row in self._dash_geom:
            m.geom_group[row] = np.where(drawn, scene.GROUP_MARKING, scene.GROUP_PARKED)
            m.geom_pos[row, 0] = np.where(shown, (xs + xe) / 2, xs)
            m.geom_pos[row, 2] = np.where(shown, scene.MARKING_HEIGHT_M / 2, scene.PARK_Z_M)
            m.geom_size[row, 0] = hx
            m.geom_aabb[row, 3] = hx
            m.geom_rbound[row] = np.sqrt(hx**2 + (scene.MARKING_WIDTH_M / 2) ** 2 + (scene.MARKING_HEIGHT_M / 2) ** 2)

    def _set_initial_state(self, start: EgoPose) -> None:
        m, d = self._model, self._data
        c, s = math.cos(start.heading_rad), math.sin(start.heading_rad)
        d.qvel[0:2] = (start.speed_mps * c, start.speed_mps * s)
        for name in scene.WHEELS:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"spin_{name}")
            d.qvel[m.jnt_dofadr[jid]] = start.speed_mps / self.car.wheel_radius_m
        self._apply_controls(Controls(speed_mps=start.speed_mps, steer_rad=0.0))
        self._applied: Controls | None = None  # the controls the last step applied
        mujoco.mj_forward(m, d)
        self._target_time_s = float(d.time)

    def _grow(self, pool_size: int) -> None:
        """Recompile with a bigger pool and carry the state over: the world goes on as one that started
        with ``pool_size`` bodies would, bit for bit.

        The scene is compiled at the episode's start pose, so the constants MuJoCo derives from the
        initial pose (see :meth:`reset`) are the first model's. The new bodies come after the old ones
        (bodies, geoms and mocap bodies keep their ids) and wait parked; each car keeps its slot.
        """
        old_m, old_d = self._model, self._data
        old_size = self.pool_size
        self._build(pool_size, self._start)
        m, d = self._model, self._data
        # What the world (boxes resized and switched on, dashes moved) and the sensors (the ego
        # camera mounted) changed in the model since it was compiled.
        ng, nb = old_m.ngeom, old_m.nbody
        for name in ("geom_pos", "geom_size", "geom_aabb", "geom_rbound", "geom_group", "geom_contype"):
            getattr(m, name)[:ng] = getattr(old_m, name)
        m.body_contype[:nb] = old_m.body_contype
        m.cam_pos[:], m.cam_quat[:], m.cam_fovy[:] = old_m.cam_pos, old_m.cam_quat, old_m.cam_fovy
        d.time = old_d.time
        for name in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart"):
            getattr(d, name)[:] = getattr(old_d, name)
        d.mocap_pos[: old_m.nmocap] = old_d.mocap_pos
        d.mocap_quat[: old_m.nmocap] = old_d.mocap_quat
        self._size_lw_list = self._size_lw_list + [(0.0, 0.0)] * (pool_size - old_size)
        for slot in range(old_size, pool_size):
            self._park(slot)
            heapq.heappush(self._free, slot)
        mujoco.mj_forward(m, d)
        self._generation += 1

    # ------------------------------------------------------------- the ego car

    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
        return float(self._data.time)

    def step(self, controls: Controls, duration_s: float) -> None:
        """Integrate the ego car for ``duration_s`` [s] under ``controls``.

        Runs ``round(duration_s / physics_dt_s)`` physics steps (time stays on the
        caller's clock to within half a physics step). Contacts with traffic in any
        of them are kept for :meth:`ego_contacts`.
        """
        if not (math.isfinite(controls.speed_mps) and math.isfinite(controls.steer_rad)):
            raise EpisodeError(f"non-finite controls {controls}")
        if not duration_s > 0:
            raise EpisodeError(f"step duration must be positive, got {duration_s} s")
        m, d = self._model, self._data
        self._target_time_s += duration_s
        n = max(1, round((self._target_time_s - d.time) / self.physics_dt_s))
        last = self._applied
        if last is None or not (
            _same(controls.speed_mps, last.speed_mps) and _same(controls.steer_rad, last.steer_rad)
        ):
            self._apply_controls(controls)  # else the actuators hold these controls already (MuJoCo keeps ctrl)
            self._applied = controls
        if self._contacts:
            self._contacts = {}
        if self._may_touch(n * self.physics_dt_s):
            hits = self._hits
            for _ in range(n):
                mujoco.mj_step(m, d)
                if hits[0] > 0:
                    self._record_contacts()
        else:  # no traffic box within reach: no contact in any of the n steps, so no need to look after each
            mujoco.mj_step(m, d, n)
        self._dirty = True

    def _may_touch(self, duration_s: float) -> bool:
        """Whether the chassis can reach a traffic box within ``duration_s`` [s]; when False, no contact
        can occur in the step. Compares footprints' bounding rectangles along x and y: each box's (it
        stands still during the step: a mocap body) with the chassis' at its yaw now, grown by how far
        its corners can move in the step (its velocity and yaw rate now, plus generous bounds on what
        they can gain in it, ``_REACH_*``). A chassis tilted past ``_REACH_MIN_UP`` may always touch."""
        boxes = self._boxes_xyr
        if not boxes:
            return False
        px, py, _pz, w, x, y, z = self._qpos[0:7].tolist()
        vx, vy, _vz, _ox, _oy, oz = self._qvel[0:6].tolist()
        if 1.0 - 2.0 * (x * x + y * y) < _REACH_MIN_UP:  # the body's z axis far from vertical
            return True
        c = abs(1.0 - 2.0 * (y * y + z * z))  # |cos yaw|, |sin yaw| of the chassis' x axis
        s = abs(2.0 * (w * z + x * y))
        hx, hy, half_diag = self._chassis_half
        # How far any point of the chassis can move in the step, beyond its velocity now: along x or y [m].
        turn = (abs(oz) + _REACH_YAW_RATE_MARGIN_RADPS) * duration_s * half_diag
        extra = 0.5 * _REACH_ACCEL_MPS2 * duration_s * duration_s + turn + _REACH_MARGIN_M
        ex = hx * c + hy * s + abs(vx) * duration_s + extra
        ey = hx * s + hy * c + abs(vy) * duration_s + extra
        return any(abs(bx - px) <= ex + ax and abs(by - py) <= ey + ay for bx, by, ax, ay in boxes)

    def _apply_controls(self, controls: Controls) -> None:
        car = self.car
        lim = car.max_steer_rad
        delta = min(max(controls.steer_rad, -lim), lim)
        big_l, half_t = car.wheelbase_m, car.track_m / 2
        tan_d = math.tan(delta)
        steer_l = math.atan(big_l * tan_d / (big_l - half_t * tan_d))
        steer_r = math.atan(big_l * tan_d / (big_l + half_t * tan_d))
        v = controls.speed_mps
        yaw_rate = v * tan_d / big_l  # kinematic bicycle about the rear axle [rad/s]
        r = car.wheel_radius_m
        # Front wheels roll on wider circles than the rear axle: |v| * sqrt(tan^2 + (1 -+ t tan / 2L)^2).
        k = half_t * tan_d / big_l
        front_l = abs(v) * math.sqrt(tan_d * tan_d + (1 - k) ** 2)
        front_r = abs(v) * math.sqrt(tan_d * tan_d + (1 + k) ** 2)
        ctrl = self._data.ctrl
        ctrl[0] = min(max(steer_l, -lim), lim)
        ctrl[1] = min(max(steer_r, -lim), lim)
        ctrl[2] = (v - yaw_rate * half_t) / r
        ctrl[3] = (v + yaw_rate * half_t) / r
        ctrl[4] = front_l / r
        ctrl[5] = front_r / r

    def _quat(self) -> list[float]:
        return self._qpos[3:7].tolist()

    def ego_pose(self) -> EgoPose:
        """The chassis now: footprint centre, yaw, forward speed, yaw rate, size."""
        px, py, _pz, w, x, y, z = self._qpos[0:7].tolist()
        vx, vy, _vz, ox, oy, oz = self._qvel[0:6].tolist()  # free joint: angular velocity in the body frame
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        yaw_rate = 2 * (x * z - w * y) * ox + 2 * (y * z + w * x) * oy + (1 - 2 * (x * x + y * y)) * oz
        return EgoPose(
            x_m=px,
            y_m=py,
            heading_rad=yaw,
            speed_mps=vx * math.cos(yaw) + vy * math.sin(yaw),
            yaw_rate_radps=yaw_rate,
            length_m=self.car.length_m,
            width_m=self.car.width_m,
        )

    @property
    def ego_z_m(self) -> float:
        """Height of the ego frame's origin above the road [m]: about 0 (tyres sink ~0.2 mm)."""
        return float(self._data.qpos[2])

    def ego_roll_pitch_rad(self) -> tuple[float, float]:
        """The chassis' roll and pitch (pitch positive nose down) [rad]."""
        w, x, y, z = self._quat()
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        return roll, pitch

    # ------------------------------------------------------------- traffic pool

    def _park(self, slot: int) -> None:
        d = self._data
        d.mocap_pos[self._pool_mocap[slot]] = (10.0 * slot, 0.0, scene.PARK_Z_M)
        d.mocap_quat[self._pool_mocap[slot]] = (1.0, 0.0, 0.0, 0.0)
        self._set_active(np.array([slot]), on=False)

    def _set_active(self, slots: np.ndarray, *, on: bool) -> None:
        """Switch pool bodies between in the scene (contacts on, seen) and parked (contacts off, hidden)."""
        m = self._model
        value = scene.CONTYPE_TRAFFIC if on else 0
        m.geom_contype[self._pool_geom[slots]] = value
        m.geom_group[self._pool_geom[slots]] = scene.GROUP_TRAFFIC if on else scene.GROUP_PARKED
        # MuJoCo's broad phase filters whole bodies by the OR of their geoms' bits, compiled once.
        m.body_contype[self._pool_body[slots]] = value

    def _resize(self, slots: np.ndarray, length_m: np.ndarray, width_m: np.ndarray) -> None:
        m = self._model
        g = self._pool_geom[slots]
        hx, hy, hz = length_m / 2, width_m / 2, scene.TRAFFIC_HEIGHT_M / 2
        m.geom_size[g, 0] = hx
        m.geom_size[g, 1] = hy
        # Collision culling uses the bounding sphere and box compiled from the size; keep them true.
        m.geom_rbound[g] = np.sqrt(hx * hx + hy * hy + hz * hz)
        m.geom_aabb[g, 3] = hx
        m.geom_aabb[g, 4] = hy
        for k, length, width in zip(slots.tolist(), length_m.tolist(), width_m.tolist(), strict=True):
            self._size_lw_list[k] = (length, width)

    def mirror(self, vehicles: Sequence[VehicleState]) -> None:
        """Make the pool show exactly ``vehicles`` (the other cars, not the ego's SUMO twin).

        Each vehicle keeps its pool slot while it stays; a vehicle that is gone frees its
        slot (parked under the road, contacts off); a new one takes the lowest free slot.
        Each body is a box of the vehicle's length and width, ``TRAFFIC_HEIGHT_M`` tall,
        standing on the road at the vehicle's centre and heading.
        """
        self._dirty = True
        ids = tuple([v.id for v in vehicles])
        if ids != self._mirrored_ids:  # cars came or went (else each keeps its slot, in the same order)
            self._assign_slots(ids)
        if not vehicles:
            self._boxes_xyr = []
            return
        sizes = self._size_lw_list
        hz = scene.TRAFFIC_HEIGHT_M / 2
        cos, sin, isfinite = math.cos, math.sin, math.isfinite
        rows, resized, boxes = [], [], []
        total = 0.0
        for k, v in zip(self._mirrored_slots, vehicles, strict=True):
            x, y, h, length, width = v.x_m, v.y_m, v.heading_rad, v.length_m, v.width_m
            ch, sh = cos(h / 2), sin(h / 2)
            rows.append((x, y, hz, ch, 0.0, 0.0, sh))
            total += x + y + ch + sh
            if sizes[k] != (length, width):
                if not (length > 0 and width > 0 and isfinite(length * width)):
                    raise EpisodeError(f"mirror(): vehicle {v.id} has a bad size {length} x {width} m")
                resized.append((k, length, width))
            # |cos h| and |sin h| from the half angle's: the footprint's half extents along x and y [m]
            c, s = abs(1.0 - 2.0 * sh * sh), abs(2.0 * sh * ch)
            hl, hw = length / 2, width / 2
            boxes.append((x, y, hl * c + hw * s, hl * s + hw * c))
        if not isfinite(total):
            raise EpisodeError("mirror(): a vehicle has a non-finite pose")
        a = np.array(rows, dtype=np.float64)
        mocap = self._mirrored_mocap
        self._mocap_pos[mocap] = a[:, 0:3]
        self._mocap_quat[mocap] = a[:, 3:7]
        if resized:
            r = np.array(resized)
            self._resize(r[:, 0].astype(np.int64), r[:, 1], r[:, 2])
        if self._new_slots:
            self._set_active(np.array(self._new_slots, dtype=np.int64), on=True)
            self._new_slots = []
        self._boxes_xyr = boxes

    def _assign_slots(self, ids: tuple[str, ...]) -> None:
        """Free the slots of the cars not in ``ids``, give the new ones the lowest free slots (growing the
        pool when they run out), and note the slots of ``ids`` in their order for :meth:`mirror`."""
        present = set(ids)
        if len(present) != len(ids):
            raise EpisodeError("mirror(): the same vehicle id appears twice")
        for vid in [k for k in self._slot_of if k not in present]:
            slot = self._slot_of.pop(vid)
            del self._id_of[slot]
            self._park(slot)
            heapq.heappush(self._free, slot)
        new = [vid for vid in ids if vid not in self._slot_of]
        if len(new) > len(self._free):
            size = self.pool_size
            while size - len(self._slot_of) < len(new):
                size *= 2
            self._grow(size)
        for vid in new:
            slot = heapq.heappop(self._free)
            self._slot_of[vid], self._id_of[slot] = slot, vid
            self._new_slots.append(slot)
        slots = tuple(self._slot_of[vid] for vid in ids)
        mocap = self._pool_mocap[list(slots)]
        first = int(mocap[0]) if len(mocap) else 0
        # Consecutive mocap bodies (cars that kept their slots in order) are written as a slice: half the cost.
        contiguous = bool(np.array_equal(mocap, np.arange(first, first + len(mocap))))
        self._mirrored_ids, self._mirrored_slots = ids, slots
        self._mirrored_mocap = slice(first, first + len(mocap)) if contiguous else mocap

    def pool_slots(self) -> dict[str, int]:
        """Vehicle id -> pool slot of the cars mirrored now."""
        return dict(self._slot_of)

    # ----------------------------------------------------------------- contacts

    def _record_contacts(self) -> None:
        d = self._data
        n = d.ncon
        if n == 0:
            return
        con = d.contact
        geom = con.geom[:n]
        slot = np.maximum(self._slot_of_geom[geom[:, 0]], self._slot_of_geom[geom[:, 1]])
        for i in np.flatnonzero(slot >= 0):
            other = self._id_of.get(int(slot[i]))
            if other is None:
                continue
            depth = -float(con.dist[i])
            known = self._contacts.get(other)
            if known is None or depth > known.depth_m:
                px, py = float(con.pos[i, 0]), float(con.pos[i, 1])
                self._contacts[other] = Contact(other_id=other, x_m=px, y_m=py, depth_m=depth)

    def ego_contacts(self) -> list[Contact]:
        """Contacts between the ego car and traffic during the last :meth:`step`.

        One :class:`Contact` per other car (its deepest point over all physics steps),
        sorted by id. Empty when nothing touched.
        """
        return [self._contacts[k] for k in sorted(self._contacts)]

    # ------------------------------------------------------ for the sensors only

    def _mj(self) -> MjHandles:
        """MuJoCo handles with kinematics up to date with the last step and mirror (sensor modules only)."""
        if not self.visuals:
            raise RuntimeError("a sensor on a World built without visuals (World(visuals=False)) would see no paint")
        if self._dirty:
            m, d = self._model, self._data
            self._place_dashes(float(self._qpos[0]))
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            self._dirty = False
        return MjHandles(
            model=self._model,
            data=self._data,
            generation=self._generation,
            ego_body_id=self._ego_body,
            ego_camera_id=self._ego_cam,
            topdown_camera_id=self._topdown_cam,
            lidar_site_id=self._lidar_site,
        )
