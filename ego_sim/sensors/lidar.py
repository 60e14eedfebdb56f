"""The ego car's roof lidar: rays cast in the MuJoCo scene with ``mj_multiRay``, plus Gaussian range noise.

Geometry of a scan (all of it from :class:`~ego_sim.types.LidarSpec`):

* origin: ``spec.z_m`` above the ego frame's origin, along the chassis' up axis
  (the sensor rides on the chassis and tilts with it);
* ``spec.channels`` elevations evenly spaced from ``elevation_min_deg`` to
  ``elevation_max_deg``; azimuths ``0, step, 2 step, ... < 360`` deg,
  counter-clockwise from the chassis' forward axis;
* a ray returns the nearest surface within ``max_range_m``; rays with no hit
  are dropped. The road and grass planes return ground points, the other cars
  and the ego car's own chassis and wheels return points too (the paper filters
  the ego's with a bounding box). Not seen: the invisible tyre spheres that
  carry the car, the unused (parked) traffic pool, and the lane paint, which
  a lidar sees as the road it lies flush on (its boxes are 2 mm thick only so
  the camera does not z-fight them with the asphalt; leaving their 40-odd
  boxes out of ``mj_multiRay`` took its 5,760 rays from 2.1 to 1.6 ms, measured
  here with four cars around the ego).

Noise: each returned range gets ``N(0, noise_std_m^2)`` added along its ray
(one draw per ray of the pattern, hit or not, so the stream's use does not
depend on the scene). Points are returned in the ego frame: x forward, y left,
z up, origin on the road under the ego's centre, axes turned by the ego's yaw
only (z is the height above the road).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ego_sim.errors import UserError
from ego_sim.types import FloatArray, LidarScan, LidarSpec
from ego_sim.world.scene import GROUP_EGO, GROUP_GROUND, GROUP_TRAFFIC
from ego_sim.world.world import World


def ray_directions(spec: LidarSpec) -> FloatArray:
    """Unit ray directions in the sensor frame (x forward, y left, z up), (channels * n_azimuth, 3).

    Ordered channel-major: all azimuths of the lowest channel first.
    """
    n_az = math.floor(360.0 / spec.azimuth_step_deg + 1e-9)
    az = np.radians(np.arange(n_az) * spec.azimuth_step_deg)
    if spec.channels == 1:
        el = np.radians(np.array([spec.elevation_min_deg]))
    else:
        el = np.radians(np.linspace(spec.elevation_min_deg, spec.elevation_max_deg, spec.channels))
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    dirs = np.stack(np.broadcast_arrays(ce * np.cos(az), ce * np.sin(az), se), axis=-1)
    return np.ascontiguousarray(dirs.reshape(-1, 3))


class Lidar:
    """The ego's 3D lidar.

    Args:
        world: the world whose ego car carries the lidar.
        spec: channels, resolution, range, mount height, noise.
        rng: the episode's lidar stream; each scan draws from it.
    """

    def __init__(self, world: World, spec: LidarSpec, rng: np.random.Generator) -> None:
        if spec.channels < 1 or not 0 < spec.azimuth_step_deg <= 360 or not spec.max_range_m > 0:
            raise UserError(f"bad lidar pattern {spec}", where="lidar")
        if spec.elevation_min_deg > spec.elevation_max_deg:
            raise UserError("the lowest channel is above the highest", where="lidar")
        if not spec.noise_std_m >= 0:
            raise UserError(f"lidar noise std {spec.noise_std_m} m must be >= 0", where="lidar")
        self.world = world
        self.spec = spec
        self._rng = rng
        self._local = ray_directions(spec)
        n = len(self._local)
        self._geomid = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n, dtype=np.float64)
        self._groups = np.zeros(6, dtype=np.uint8)
        for g in (GROUP_GROUND, GROUP_TRAFFIC, GROUP_EGO):
            self._groups[g] = 1

    @property
    def n_rays(self) -> int:
        return len(self._local)

    def scan(self, time_s: float) -> LidarScan:
        """One full revolution now (all rays at one instant), stamped ``time_s`` [s]."""
        h = self.world._mj()
        d = h.data
        rot = d.xmat[h.ego_body_id].reshape(3, 3)
        body_pos = d.xpos[h.ego_body_id]
        origin = body_pos + rot[:, 2] * self.spec.z_m
        world_dirs = self._local @ rot.T
        mujoco.mj_multiRay(
            h.model,
            d,
            origin,
            world_dirs.reshape(-1),
            self._groups,
            1,  # static geoms (the road) count
            -1,  # no body excluded: the ego's own chassis returns points too
            self._geomid,
            self._dist,
            None,
            self.n_rays,
            self.spec.max_range_m,
        )
        noise = self._rng.standard_normal(self.n_rays) * self.spec.noise_std_m
        hit = (self._geomid >= 0) & (self._dist <= self.spec.max_range_m)
        r = self._dist[hit] + noise[hit]
        points_world = origin + world_dirs[hit] * r[:, None]
        # Ego frame: translate to the footprint centre on the road, turn by -yaw.
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        dx = points_world[:, 0] - body_pos[0]
        dy = points_world[:, 1] - body_pos[1]
        pts = np.empty_like(points_world)
        pts[:, 0] = c * dx + s * dy
        pts[:, 1] = -s * dx + c * dy
        pts[:, 2] = points_world[:, 2]
        return LidarScan(time_s=time_s, points_m=pts)
