"""The MuJoCo scene as MJCF text: road, lane markings, grass, light, the ego car, the traffic pool.

Only text is built here; :mod:`ego_sim.world.world` compiles it. The MJCF
world frame is SUMO's network frame (x along the road, y to the left of the
driving direction, z up, metres); the road surface is the plane z = 0.

Geom groups (MuJoCo's ``geom_group``) say who sees what:

* 0: road, shoulder, grass; 1: lane markings; 2: traffic cars;
* 3: the ego car's visible parts (chassis, wheel discs): the lidar hits
  them and the top-down view shows them, the ego camera does not (it would
  see the inside of the roof: the camera sits in the roof line);
* 4: the ego's collision spheres for the tyres: nobody sees them;
* 5: traffic pool bodies while parked (unused), and dash slots far behind
  the ego or past the road's end: nobody sees them, and the lidar's ray cast
  skips them (``World`` switches a body between 2 and 5, a dash between 1 and 5).

Collision bits (``contype`` / ``conaffinity``): bit 1 = ground, bit 2 =
traffic. The road plane (type 1) touches only the tyre spheres (affinity 1);
traffic boxes (type 2) touch only the ego chassis (affinity 2). Markings,
grass and parked pool bodies collide with nothing. Traffic bodies are mocap
bodies (kinematic, infinitely heavy): a contact with one pushes the ego car. MuJoCo collides a plane as
infinite whatever its size, so the road plane also carries the car on the
grass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ego_sim import vtypes
from ego_sim.types import CameraSpec, LidarSpec, RoadGeometry

GROUP_GROUND = 0
GROUP_MARKING = 1
GROUP_TRAFFIC = 2
GROUP_EGO = 3
GROUP_TYRE = 4
GROUP_PARKED = 5

CONTYPE_GROUND = 1
CONTYPE_TRAFFIC = 2

MARKING_WIDTH_M = 0.15
"""Width of every painted line [m] (German motorways use 0.15 m)."""
MARKING_HEIGHT_M = 0.004
"""Paint is a box this thick on the road plane, so it never z-fights with the asphalt [m]."""
DASH_LENGTH_M = 3.0
"""Length of one dash of the line between lanes [m]."""
DASH_GAP_M = 6.0
"""Gap between two dashes [m]: period 9 m, as on German rural roads (3 m line, 6 m gap)."""
DASH_PERIOD_M = DASH_LENGTH_M + DASH_GAP_M
DASH_BEHIND_M = 60.0
DASH_AHEAD_M = 240.0
"""The dashes exist from ``DASH_BEHIND_M`` behind the ego's centre to ``DASH_AHEAD_M`` ahead of it [m]:
MuJoCo's renderer costs about 5 us per drawn geom on Mesa, and beyond 240 m a dash is a fraction
of a pixel tall in the camera. Dashes start at the edge's start, one every ``DASH_PERIOD_M``."""
DASH_SLOTS = math.ceil((DASH_BEHIND_M + DASH_AHEAD_M) / DASH_PERIOD_M) + 1
DASH_DRAWN_BEHIND_M = 20.0
"""Of those, only the dashes that end less than this far behind the ego's centre are drawn [m]:
the ego camera looks ahead and the top-down video's view begins 15 m behind the ego; the others
(about 9 us of Mesa's time each) wait in the parked group, like the slots past the road's end."""
SHOULDER_M = 0.5
"""Asphalt beyond each solid edge line, before the grass begins [m]."""
GRASS_M = 40.0
"""Width of the grass strip on each side of the asphalt [m]."""
ROAD_RUNOUT_M = 60.0
"""Asphalt and grass continue this far before the edge's start and after its end [m]."""
TRAFFIC_HEIGHT_M = 1.5
"""Height of every traffic car's box, standing on the road [m]."""
PARK_Z_M = -100.0
"""Height where unused pool bodies wait, far below the road [m]."""

ASPHALT_RGBA = "0.22 0.22 0.23 1"
GRASS_RGBA = "0.20 0.42 0.16 1"
PAINT_RGBA = "0.95 0.95 0.95 1"
TRAFFIC_RGBA = "0.15 0.35 0.85 1"
EGO_RGBA = "0.85 0.15 0.12 1"
TYRE_RGBA = "0.05 0.05 0.05 1"


@dataclass(frozen=True, slots=True)
class CarParams:
    """The ego car's physical parameters (a mid-size saloon).

    Attributes:
        length_m, width_m: chassis footprint [m]; default: the ego twin's in ``sumo_net/vtypes.add.xml``.
        height_m: top of the chassis above the road [m].
        clearance_m: bottom of the chassis box above the road [m].
        chassis_mass_kg: sprung mass [kg]; the wheels and knuckles add ``4 * wheel_mass_kg + 2 * knuckle_mass_kg``.
        com_height_m: height of the chassis' centre of mass above the road [m].
        wheelbase_m: distance between the axles [m], centred on the chassis.
        track_m: distance between the left and right wheel centres [m].
        wheel_radius_m: rolling radius [m].
        wheel_width_m: tyre width (drawing only) [m].
        wheel_mass_kg: one wheel [kg]; its spin inertia is ``wheel_spin_inertia_kgm2``.
        wheel_spin_inertia_kgm2: a wheel's moment of inertia about its axle [kg m^2].
        knuckle_mass_kg: one front steering knuckle [kg].
        tyre_friction: sliding friction coefficient of tyre on asphalt (dry: about 1).
        max_steer_rad: mechanical steering limit of the front wheels [rad].
        steer_kp_nm_per_rad, steer_kv_nms_per_rad: steering servo gains [N m/rad], [N m s/rad].
        drive_kv_nms_per_rad: drive servo gain of each rear wheel, torque per wheel-speed error [N m s/rad].
        max_wheel_torque_nm: drive and brake torque limit per rear wheel [N m]; it bounds
            acceleration at about 2 * torque / radius / mass (3.3 m/s^2).
        max_brake_torque_nm: brake torque limit per front wheel [N m]; front brakes act only
            when the wheel spins faster than its target, so braking reaches about
            (2 * max_wheel_torque + 2 * max_brake_torque) / radius / mass (6.6 m/s^2).
    """

    length_m: float = field(default_factory=lambda: vtypes.ego().length_m)
    width_m: float = field(default_factory=lambda: vtypes.ego().width_m)
    height_m: float = 1.45
    clearance_m: float = 0.30
    chassis_mass_kg: float = 1420.0
    com_height_m: float = 0.55
    wheelbase_m: float = 2.7
    track_m: float = 1.55
    wheel_radius_m: float = 0.32
    wheel_width_m: float = 0.22
    wheel_mass_kg: float = 20.0
    wheel_spin_inertia_kgm2: float = 1.0
    knuckle_mass_kg: float = 5.0
    tyre_friction: float = 1.0
    max_steer_rad: float = 0.6
    steer_kp_nm_per_rad: float = 3000.0
    steer_kv_nms_per_rad: float = 120.0
    drive_kv_nms_per_rad: float = 400.0
    max_wheel_torque_nm: float = 800.0
    max_brake_torque_nm: float = 800.0

    @property
    def total_mass_kg(self) -> float:
        return self.chassis_mass_kg + 4 * self.wheel_mass_kg + 2 * self.knuckle_mass_kg

    def chassis_inertia_kgm2(self) -> tuple[float, float, float]:
        """Principal moments (roll, pitch, yaw) of a uniform box of the chassis' size and mass [kg m^2]."""
        m, a, b, c = self.chassis_mass_kg, self.length_m, self.width_m, self.height_m - self.clearance_m
        return m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12


WHEELS = ("fl", "fr", "rl", "rr")


def _f(x: float) -> str:
    return f"{x:.6g}"


def _box(name: str, x: float, y: float, z: float, hx: float, hy: float, hz: float, rgba: str, group: int) -> str:
    return (
        f'<geom name="{name}" type="box" pos="{_f(x)} {_f(y)} {_f(z)}" size="{_f(hx)} {_f(hy)} {_f(hz)}"'
        f' rgba="{rgba}" group="{group}" contype="0" conaffinity="0"/>'
    )


def road_xml(road: RoadGeometry, *, visuals: bool = True) -> list[str]:
    """Asphalt (the one collision plane), and with ``visuals`` the grass strips and lane markings."""
    x0, x1 = road.x_start_m - ROAD_RUNOUT_M, road.x_end_m + ROAD_RUNOUT_M
    cx, hx = (x0 + x1) / 2, (x1 - x0) / 2
    y_lo, y_hi = road.right_edge_y_m - SHOULDER_M, road.left_edge_y_m + SHOULDER_M
    cy, hy = (y_lo + y_hi) / 2, (y_hi - y_lo) / 2
    # The plane's third size is MuJoCo's rendering grid spacing; a spacing as large as the plane gives
    # MuJoCo's coarsest grid, 2 x 2 quads (its grid always has an even count plus two padding cells).
    out = [
        f'<geom name="road" type="plane" pos="{_f(cx)} {_f(cy)} 0" size="{_f(hx)} {_f(hy)} {_f(max(hx, hy))}"'
        f' rgba="{ASPHALT_RGBA}" group="{GROUP_GROUND}" contype="{CONTYPE_GROUND}" conaffinity="0"'
        ' condim="3" friction="1 0.005 0.0001"/>',
    ]
    if not visuals:
        return out
    half_g = GRASS_M / 2
    for side, y in (("right", y_lo - half_g), ("left", y_hi + half_g)):
        out.append(
            f'<geom name="grass_{side}" type="plane" pos="{_f(cx)} {_f(y)} 0" size="{_f(hx)} {_f(half_g)} {_f(hx)}"'
            f' rgba="{GRASS_RGBA}" group="{GROUP_GROUND}" contype="0" conaffinity="0"/>'
        )
    hz = MARKING_HEIGHT_M / 2
    hw = MARKING_WIDTH_M / 2
    # Solid edge lines, each centred on the road border it marks.
    for side, y in (("right", road.right_edge_y_m), ("left", road.left_edge_y_m)):
        out.append(_box(f"edge_{side}", cx, y, hz, hx, hw, hz, PAINT_RGBA, GROUP_MARKING))
    # Dashed lines between lanes, centred on the shared border. Only a window of dashes around the ego
    # exists (World moves them along as the ego drives); here they sit at the road's start.
    for k in range(road.n_lanes - 1):
        y = road.lane_borders_y_m(k)[1]
        for i in range(DASH_SLOTS):
            xs = road.x_start_m + i * DASH_PERIOD_M
            out.append(
                _box(
                    f"dash_{k}_{i}", xs + DASH_LENGTH_M / 2, y, hz, DASH_LENGTH_M / 2, hw, hz, PAINT_RGBA, GROUP_MARKING
                )
            )
    return out


def ego_pose_text(x_m: float, y_m: float, heading_rad: float) -> tuple[str, str, str]:
    """The ego's initial x [m], y [m] and heading [rad] as the scene's text writes them."""
    return _f(x_m), _f(y_m), _f(heading_rad)


def ego_xml(
    car: CarParams, x_m: float, y_m: float, heading_rad: float, camera: CameraSpec | None, lidar: LidarSpec | None
) -> list[str]:
    """The ego car: a free chassis whose body frame is the ego frame (origin on the road under its centre).

    The camera ``ego_cam`` and the site ``lidar`` are mounted from the specs (defaults when None);
    the sensor classes rewrite the camera's pose and field of view from their own spec.
    """
    half_l, half_w = car.length_m / 2, car.width_m / 2
    hz = (car.height_m - car.clearance_m) / 2
    ixx, iyy, izz = car.chassis_inertia_kgm2()
    a = car.wheelbase_m / 2
    t = car.track_m / 2
    r = car.wheel_radius_m
    x_text, y_text, heading_text = ego_pose_text(x_m, y_m, heading_rad)
    out = [
        f'<body name="ego" pos="{x_text} {y_text} 0" euler="0 0 {heading_text}">',
        '<freejoint name="ego_root"/>',
        f'<inertial pos="0 0 {_f(car.com_height_m)}" mass="{_f(car.chassis_mass_kg)}"'
        f' diaginertia="{_f(ixx)} {_f(iyy)} {_f(izz)}"/>',
        f'<geom name="ego_chassis" type="box" pos="0 0 {_f(car.clearance_m + hz)}"'
        f' size="{_f(half_l)} {_f(half_w)} {_f(hz)}" rgba="{EGO_RGBA}" group="{GROUP_EGO}"'
        f' contype="0" conaffinity="{CONTYPE_TRAFFIC}"/>',
    ]
    cam = camera or CameraSpec()
    p = cam.pitch_down_rad
    # A MuJoCo camera looks along its own -z with +x right and +y up in the image.
    out.append(
        f'<camera name="ego_cam" pos="{_f(cam.x_m)} 0 {_f(cam.z_m)}"'
        f' xyaxes="0 -1 0 {_f(math.sin(p))} 0 {_f(math.cos(p))}" fovy="{_f(cam.fovy_deg)}"/>'
    )
    out.append(f'<site name="lidar" pos="0 0 {_f((lidar or LidarSpec()).z_m)}" size="0.05" group="5"/>')
    wheel_inertia = (
        f'<inertial pos="0 0 0" mass="{_f(car.wheel_mass_kg)}" diaginertia="{_f(car.wheel_spin_inertia_kgm2 * 0.6)}'
        f' {_f(car.wheel_spin_inertia_kgm2)} {_f(car.wheel_spin_inertia_kgm2 * 0.6)}"/>'
    )
    for name in WHEELS:
        wx = a if name[0] == "f" else -a
        wy = t if name[1] == "l" else -t
        wheel = [
            f'<body name="wheel_{name}">',
            f'<joint name="spin_{name}" type="hinge" axis="0 1 0" damping="0.2"/>',
            wheel_inertia,
            f'<geom name="tyre_{name}" type="sphere" size="{_f(r)}" group="{GROUP_TYRE}" contype="0"'
            f' conaffinity="{CONTYPE_GROUND}" condim="3" friction="{_f(car.tyre_friction)} 0.005 0.0001"'
            ' rgba="0 0 0 0"/>',
            f'<geom name="wheel_disc_{name}" type="cylinder" size="{_f(r)} {_f(car.wheel_width_m / 2)}"'
            f' zaxis="0 1 0" rgba="{TYRE_RGBA}" group="{GROUP_EGO}" contype="0" conaffinity="0"/>',
            "</body>",
        ]
        if name[0] == "f":
            out += [
                f'<body name="knuckle_{name}" pos="{_f(wx)} {_f(wy)} {_f(r)}">',
                f'<joint name="steer_{name}" type="hinge" axis="0 0 1" range="{_f(-car.max_steer_rad)}'
                f' {_f(car.max_steer_rad)}" armature="0.5" damping="5"/>',
                f'<inertial pos="0 0 0" mass="{_f(car.knuckle_mass_kg)}" diaginertia="0.05 0.05 0.05"/>',
                *wheel,
                "</body>",
            ]
        else:
            wheel[0] = f'<body name="wheel_{name}" pos="{_f(wx)} {_f(wy)} {_f(r)}">'
            out += wheel
    out.append("</body>")
    return out


def actuators_xml(car: CarParams) -> list[str]:
    """Steering servos on the front knuckles, speed servos on the rear wheels (rear-wheel drive),
    brakes on the front wheels.

    Actuator order (``mjData.ctrl``): steer_fl, steer_fr [rad], drive_rl, drive_rr, brake_fl,
    brake_fr (target wheel speeds [rad/s]).
    """
    out = ["<actuator>"]
    for name in ("fl", "fr"):
        out.append(
            f'<position name="steer_{name}" joint="steer_{name}" kp="{_f(car.steer_kp_nm_per_rad)}"'
            f' kv="{_f(car.steer_kv_nms_per_rad)}" ctrlrange="{_f(-car.max_steer_rad)} {_f(car.max_steer_rad)}"/>'
        )
    for name in ("rl", "rr"):
        out.append(
            f'<velocity name="drive_{name}" joint="spin_{name}" kv="{_f(car.drive_kv_nms_per_rad)}"'
            f' forcerange="{_f(-car.max_wheel_torque_nm)} {_f(car.max_wheel_torque_nm)}"/>'
        )
    for name in ("fl", "fr"):
        # A brake, not a motor: the torque can only oppose forward spin (the upper force limit is 0).
        out.append(
            f'<velocity name="brake_{name}" joint="spin_{name}" kv="{_f(car.drive_kv_nms_per_rad)}"'
            f' forcerange="{_f(-car.max_brake_torque_nm)} 0"/>'
        )
    out.append("</actuator>")
    return out


def traffic_xml(pool_size: int) -> list[str]:
    """``pool_size`` mocap bodies with one box each, parked under the road with contacts off."""
    out = []
    for i in range(pool_size):
        out += [
            f'<body name="traffic_{i}" mocap="true" pos="0 {_f(10.0 * i)} {_f(PARK_Z_M)}">',
            f'<geom name="traffic_{i}" type="box" size="2.25 0.9 {_f(TRAFFIC_HEIGHT_M / 2)}" rgba="{TRAFFIC_RGBA}"'
            f' group="{GROUP_TRAFFIC}" contype="0" conaffinity="0"/>',
            "</body>",
        ]
    return out


def scene_xml(
    road: RoadGeometry,
    *,
    car: CarParams,
    ego_x_m: float,
    ego_y_m: float,
    ego_heading_rad: float,
    pool_size: int,
    physics_dt_s: float,
    camera: CameraSpec | None,
    lidar: LidarSpec | None,
    visuals: bool = True,
) -> str:
    """The whole scene as one MJCF document; without ``visuals`` the road is its asphalt only (:class:`World`)."""
    off_w = max(64, camera.width_px if camera else 64)
    off_h = max(64, camera.height_px if camera else 64)
    parts = [
        '<mujoco model="ego_sim">',
        '<compiler angle="radian" autolimits="true"/>',
        # implicitfast integrates the actuators' and joints' damping implicitly: the stiff speed servos
        # stay stable at a physics step of several milliseconds.
        f'<option timestep="{_f(physics_dt_s)}" integrator="implicitfast" solver="Newton" iterations="20"'
        ' ls_iterations="8" tolerance="1e-8" cone="pyramidal" jacobian="dense"/>',
        # extent fixes MuJoCo's length scale for the clip planes: near = 0.003 * 100 m, far = 5 * 100 m.
        '<statistic extent="100" center="0 0 0"/>',
        "<visual>",
        f'<global offwidth="{off_w}" offheight="{off_h}" fovy="45"/>',
        # offsamples=0: no multisample buffer, whose resolve-and-read costs ~25 ms per frame on Mesa's CPU renderer.
        # numquads=1: MuJoCo draws each box face as numquads x numquads quads (default 4, for smooth
        # lighting, which flat faces under directional lights do not need); one quad per face took the
        # camera's draw + read-back from 0.67 to 0.41 ms a frame (bench/sensors_render.py).
        '<quality offsamples="0" shadowsize="0" numquads="1"/>',
        '<map znear="0.003" zfar="5"/>',
        '<headlight ambient="0.35 0.35 0.35" diffuse="0.25 0.25 0.25" specular="0 0 0"/>',
        "</visual>",
        "<worldbody>",
        '<light name="sun" directional="true" pos="0 0 100" dir="0.3 0.2 -1" diffuse="0.6 0.6 0.6"'
        ' specular="0 0 0" castshadow="false"/>',
        *road_xml(road, visuals=visuals),
        *ego_xml(car, ego_x_m, ego_y_m, ego_heading_rad, camera, lidar),
        '<camera name="topdown" mode="fixed" pos="0 0 60" xyaxes="1 0 0 0 1 0" projection="orthographic" fovy="40"/>',
        *traffic_xml(pool_size),
        "</worldbody>",
        *actuators_xml(car),
        # Counts the chassis' contacts; only traffic boxes can touch it (collision bits above).
        '<sensor><contact name="ego_hits" geom1="ego_chassis" data="found" num="1"/></sensor>',
        "</mujoco>",
    ]
    return "\n".join(parts)
