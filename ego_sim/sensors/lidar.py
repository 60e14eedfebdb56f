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

Cast, culled: most rays end on the ground planes, or nowhere (the upper channels: nothing in
the scene is taller than the mount). ``mj_multiRay`` spends the same on every ray, so a scan
gives it only the rays that can end on anything else: the ego body's own geoms (a fixed set
of rays, found once by a slab test in the sensor frame) and, for every other visible geom,
the rays between the azimuths and elevations that bound its bounding sphere and its height
extent (``_MARGIN_M`` of slack on every bound). Every other ray gets its ground hit from the
plane test's own arithmetic (``-lpnt_z / lvec_z`` in the plane's frame, which is the world's:
the same bits), unless it lands within the margin of a plane's edge, where ``mj_multiRay``
decides. The scans are identical to casting every ray (``cull=False``; checked over whole
episodes and in ``tests/test_sensors.py``); about 490 of the 5,760 rays are cast in the
paper's scenes (most of them the ones that end on the ego's own roof and bonnet), and a scan
costs about 0.5 ms instead of 1.2 ms (``bench/sensors_render.py``). The rest of a scan is NumPy
on a few thousand rays, where each call's overhead counts: rows are gathered by index (``take``),
not by boolean mask (a tenth of the cost for (n, 3) arrays), and which geoms the lidar sees is
worked out again only when the world changes a geom group.

Noise: each returned range gets ``N(0, noise_std_m^2)`` added along its ray
(one draw per ray of the pattern, hit or not, so the stream's use does not
depend on the scene). Points are returned in the ego frame: x forward, y left,
z up, origin on the road under the ego's centre, axes turned by the ego's yaw
only (z is the height above the road).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError
from ego_sim.types import FloatArray, LidarScan, LidarSpec
from ego_sim.world.scene import GROUP_EGO, GROUP_GROUND, GROUP_TRAFFIC
from ego_sim.world.world import MjHandles, World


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


_MARGIN_M = 0.01
"""Slack on every bound that picks the rays worth casting [m]: far above rounding, far below a car."""
_MJMINVAL = 1e-15
"""MuJoCo's ``mjMINVAL``: its plane test refuses a ray whose z component is not below ``-mjMINVAL``."""


class Lidar:
    """The ego's 3D lidar.

    Args:
        world: the world whose ego car carries the lidar.
        spec: channels, resolution, range, mount height, noise.
        rng: the episode's lidar stream; each scan draws from it.
        cull: give ``mj_multiRay`` only the rays that can reach something other than the
            ground planes and the others their ground hit in closed form (the same numbers:
            see the module docstring). False casts every ray with ``mj_multiRay``.
    """

    def __init__(self, world: World, spec: LidarSpec, rng: np.random.Generator, *, cull: bool = True) -> None:
        if spec.channels < 1 or not 0 < spec.azimuth_step_deg <= 360 or not spec.max_range_m > 0:
            raise UserError(f"bad lidar pattern {spec}", where="lidar")
        if spec.elevation_min_deg > spec.elevation_max_deg:
            raise UserError("the lowest channel is above the highest", where="lidar")
        if not spec.noise_std_m >= 0:
            raise UserError(f"lidar noise std {spec.noise_std_m} m must be >= 0", where="lidar")
        self.world = world
        self.spec = spec
        self._rng = rng
        self._cull = cull
        self._local = ray_directions(spec)
        n = len(self._local)
        self._n_az = n // spec.channels
        self._geomid = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n, dtype=np.float64)
        self._sub_geomid = np.empty(n, dtype=np.int32)
        self._sub_dist = np.empty(n, dtype=np.float64)
        self._noise = np.empty(n, dtype=np.float64)
        self._groups = np.zeros(6, dtype=np.uint8)
        for g in (GROUP_GROUND, GROUP_TRAFFIC, GROUP_EGO):
            self._groups[g] = 1
        first_column = self._local[:: self._n_az]
        with np.errstate(divide="ignore"):
            self._tan_el = first_column[:, 2] / np.hypot(first_column[:, 0], first_column[:, 1])  # per channel
        # A channel within 0.1 deg of straight up or down has no azimuth to speak of: always cast.
        self._steep = np.abs(first_column[:, 2]) > math.cos(math.radians(0.1))
        self._azimuth = np.arctan2(self._local[: self._n_az, 1], self._local[: self._n_az, 0])  # per column [rad]
        self._model_facts: _ModelFacts | None = None
        self._own_key: tuple[int, tuple[int, ...]] | None = None
        self._seen_key: tuple[int, int, bytes] | None = None
        self._own = self._rest = np.zeros(0, dtype=np.intp)
        self._own_rays = np.zeros(n, dtype=bool)

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw the next scans' noise from ``rng`` (another episode's lidar stream)."""
        self._rng = rng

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
        facts = self._facts(h)
        if self._cull and facts.planes is not None:
            self._cast_culled(h, facts, facts.planes, origin, rot, world_dirs)
        else:
            self._cast(h, origin, world_dirs, self._geomid, self._dist)
        noise = self._rng.standard_normal(out=self._noise)
        # Gathers by index (take) rather than by boolean mask: the same rows, a tenth of the cost for (n, 3).
        hit = np.flatnonzero((self._geomid >= 0) & (self._dist <= self.spec.max_range_m))
        r = self._dist.take(hit)
        r += noise.take(hit) * self.spec.noise_std_m
        points_world = world_dirs.take(hit, axis=0)
        points_world *= r[:, None]
        points_world += origin
        # Ego frame: translate to the footprint centre on the road, turn by -yaw.
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        dx = points_world[:, 0] - body_pos[0]
        dy = points_world[:, 1] - body_pos[1]
        pts = points_world  # z stays: the height above the road
        pts[:, 0] = c * dx + s * dy
        pts[:, 1] = -s * dx + c * dy
        return LidarScan(time_s=time_s, points_m=pts)

    # ------------------------------------------------------------------ casting

    def _cast(
        self, h: MjHandles, origin: FloatArray, dirs: FloatArray, geomid: npt.NDArray[np.int32], dist: FloatArray
    ) -> None:
        """``mj_multiRay`` for the rays ``dirs`` (k, 3) into ``geomid`` and ``dist`` (k each)."""
        mujoco.mj_multiRay(
            h.model,
            h.data,
            origin,
            np.ascontiguousarray(dirs).reshape(-1),
            self._groups,
            1,  # static geoms (the road) count
            -1,  # no body excluded: the ego's own chassis returns points too
            geomid,
            dist,
            None,
            len(dirs),
            self.spec.max_range_m,
        )

    def _cast_culled(
        self,
        h: MjHandles,
        facts: _ModelFacts,
        planes: _Planes,
        origin: FloatArray,
        rot: FloatArray,
        world_dirs: FloatArray,
    ) -> None:
        """Ground hits in closed form; ``mj_multiRay`` for the rays that may end elsewhere."""
        unsure = self._ground(planes, origin, world_dirs)
        cast = self._may_hit_solids(h, facts, origin, rot)
        cast |= unsure
        idx = np.flatnonzero(cast)
        k = len(idx)
        if k:
            self._cast(h, origin, world_dirs.take(idx, axis=0), self._sub_geomid[:k], self._sub_dist[:k])
            self._geomid[idx] = self._sub_geomid[:k]
            self._dist[idx] = self._sub_dist[:k]

    def _ground(self, planes: _Planes, origin: FloatArray, world_dirs: FloatArray) -> npt.NDArray[np.bool_]:
        """Fill every ray's result with its hit on the ground planes (MuJoCo's own arithmetic for a
        plane whose frame is the world's); return the rays this cannot settle (those that land
        within the margin of a plane's edge, and those nearly level)."""
        geomid, dist = self._geomid, self._dist
        geomid.fill(-1)
        dist.fill(-1.0)
        dz = world_dirs[:, 2]
        unsure = np.abs(dz) < 1e-9
        down = np.flatnonzero(dz < -_MJMINVAL)
        dx, dy, dz = world_dirs[:, 0].take(down), world_dirs[:, 1].take(down), dz.take(down)
        for n, level in enumerate(planes.levels):
            x = -(origin[2] - level.z_m) / dz  # MuJoCo: -lpnt[2] / lvec[2], the plane's frame being the world's
            px = origin[0] + x * dx
            py = origin[1] + x * dy
            # How far inside each plane's rectangle (a row each) the ray lands [m], negative outside.
            # MuJoCo's test |lpnt + x lvec| <= size, up to rounding: the margin leaves the close calls to it.
            depth = np.minimum(px - level.lo_x, level.hi_x - px)
            np.minimum(depth, py - level.lo_y, out=depth)
            np.minimum(depth, level.hi_y - py, out=depth)
            unsure[down[(np.abs(depth) <= _MARGIN_M).any(axis=0)]] = True
            # Planes at one height give one distance; MuJoCo keeps the first in geom order: the highest
            # rank (the first plane P, the last 1) among the planes the ray lands well inside, 0 for none.
            rank = ((depth > _MARGIN_M) * level.rank).max(axis=0)
            on = rank > 0
            if n:  # a lower level's hit is kept where it is nearer (before the first, every ray is -1)
                before = dist.take(down)
                on &= (before < 0) | (x < before)
            rays = down[on]
            dist[rays] = x[on]
            geomid[rays] = level.id_of_rank.take(rank[on])
        return unsure

    def _may_hit_solids(
        self, h: MjHandles, facts: _ModelFacts, origin: FloatArray, rot: FloatArray
    ) -> npt.NDArray[np.bool_]:
        """The rays that may reach a geom other than a plane: a superset, by bounds in the sensor frame."""
        m, d = h.model, h.data
        groups = m.geom_group  # the world moves cars in and out of sight by their group
        key = (h.generation, h.ego_body_id, groups.tobytes())
        if key != self._seen_key:
            seen = facts.solid & (self._groups[np.clip(groups, 0, len(self._groups) - 1)] == 1)
            own_body = m.geom_bodyid == h.ego_body_id
            self._seen_key = key
            self._own, self._rest = np.flatnonzero(seen & own_body), np.flatnonzero(seen & ~own_body)
        rays = self._own_mask(h, self._own, origin, rot).copy()
        rest = self._rest
        if len(rest) == 0:
            return rays
        xmat = d.geom_xmat.take(rest, axis=0).reshape(-1, 3, 3)
        aabb = m.geom_aabb.take(rest, axis=0)
        half = aabb[:, 3:]
        centre = d.geom_xpos.take(rest, axis=0)
        if aabb[:, :3].any():  # a box's bounding box is centred on it: no offset to turn
            centre += np.einsum("gij,gj->gi", xmat, aabb[:, :3])
        centre = (centre - origin) @ rot  # sensor frame
        radius = np.linalg.norm(half, axis=1) + _MARGIN_M
        # Height extent in the sensor frame: the geom's axes' components along the sensor's up axis.
        z_half = (np.abs(np.einsum("i,gij->gj", rot[:, 2], xmat)) * half).sum(axis=1) + _MARGIN_M
        rho = np.hypot(centre[:, 0], centre[:, 1])
        rho_lo = np.maximum(rho - radius, 0.0)
        rho_hi = rho + radius
        # A ray of elevation e is at height s tan(e) a horizontal distance s out; every point of
        # the geom is between rho_lo and rho_hi out and between the two heights below.
        t = self._tan_el[None, :]
        a, b = rho_lo[:, None] * t, rho_hi[:, None] * t
        channels = (np.maximum(a, b) >= (centre[:, 2] - z_half)[:, None]) & (
            np.minimum(a, b) <= (centre[:, 2] + z_half)[:, None]
        )
        channels |= self._steep[None, :]
        channels &= (rho_lo <= self.spec.max_range_m)[:, None]  # beyond the range, a hit is dropped anyway
        # Every point of the geom is within ``radius`` of its centre, so within this azimuth of it.
        some = np.flatnonzero(channels.any(axis=1))
        if len(some) == 0:
            return rays
        with np.errstate(divide="ignore", invalid="ignore"):
            half_width = np.arcsin(np.minimum(1.0, radius[some] / rho[some]))
        bearing = np.arctan2(centre[some, 1], centre[some, 0])
        off = np.abs((self._azimuth[None, :] - bearing[:, None] + math.pi) % (2 * math.pi) - math.pi)
        columns = (off <= (half_width + 1e-9)[:, None]) | (rho[some] <= radius[some])[:, None]
        # A ray may hit some geom when its channel and its column are both among that geom's: the
        # count of such geoms is (channels x geoms) @ (geoms x columns), exact in float32.
        hits = channels[some].T.astype(np.float32) @ columns.astype(np.float32)
        rays |= (hits > 0).reshape(-1)
        return rays

    def _own_mask(
        self, h: MjHandles, own: npt.NDArray[np.intp], origin: FloatArray, rot: FloatArray
    ) -> npt.NDArray[np.bool_]:
        """Rays that may hit the geoms of the body that carries the lidar: fixed in the sensor frame,
        so worked out once per model (a slab test against each geom's box, grown by the margin)."""
        key = (h.generation, tuple(own.tolist()))
        if key == self._own_key:
            return self._own_rays
        d, m = h.data, h.model
        rays = np.zeros(self.n_rays, dtype=bool)
        world_dirs = self._local @ rot.T
        for g in own.tolist():
            xmat = d.geom_xmat[g].reshape(3, 3)
            o = xmat.T @ (origin - d.geom_xpos[g]) - m.geom_aabb[g, :3]
            rays |= _slab_hits(o, world_dirs @ xmat, m.geom_aabb[g, 3:] + _MARGIN_M)
        self._own_key, self._own_rays = key, rays
        return rays

    def _facts(self, h: MjHandles) -> _ModelFacts:
        if self._model_facts is None or self._model_facts.generation != h.generation:
            self._model_facts = _ModelFacts.of(h)
        return self._model_facts


def _slab_hits(o: FloatArray, u: FloatArray, half: FloatArray) -> npt.NDArray[np.bool_]:
    """Which rays ``o + t u`` (t >= 0; ``u`` is (n, 3)) meet the box ``|p| <= half`` (its own frame)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / u
        t2 = (half - o) / u
    parallel = u == 0
    inside = np.abs(o) <= half
    lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    return np.asarray(hi.min(axis=1) >= np.maximum(lo.max(axis=1), 0.0))


@dataclass(frozen=True, slots=True)
class _Level:
    """The planes the ray cast sees at one height ``z_m`` [m], in geom order, all in the world's frame:
    their (x, y) bounds (infinite: +-inf) as (p, 1) columns, a rank each (the first p, the last 1) and
    the geom id of each rank (``id_of_rank[0]`` is -1, for no plane)."""

    z_m: float
    lo_x: FloatArray
    hi_x: FloatArray
    lo_y: FloatArray
    hi_y: FloatArray
    rank: npt.NDArray[np.int32]
    id_of_rank: npt.NDArray[np.int32]

    @staticmethod
    def of(z_m: float, ids: npt.NDArray[np.int32], lo: FloatArray, hi: FloatArray) -> _Level:
        p = len(ids)
        return _Level(
            z_m=z_m,
            lo_x=lo[:, 0:1].copy(),
            hi_x=hi[:, 0:1].copy(),
            lo_y=lo[:, 1:2].copy(),
            hi_y=hi[:, 1:2].copy(),
            rank=np.arange(p, 0, -1, dtype=np.int32)[:, None],
            id_of_rank=np.concatenate([[-1], ids[::-1]]).astype(np.int32),
        )


@dataclass(frozen=True, slots=True)
class _Planes:
    """The planes the ray cast sees, grouped by height (in the order of their first geom)."""

    levels: list[_Level]


@dataclass(frozen=True, slots=True)
class _ModelFacts:
    """What the culled cast needs to know of a compiled model (rebuilt when the world recompiles).

    ``planes``: the planes the ray cast sees, or None when one is not in the world's frame (tilted
    or turned) or the model has a height field: then every ray is cast. ``solid``: which geoms are
    neither planes nor invisible (MuJoCo skips a geom whose colour or material has alpha 0).
    """

    generation: int
    planes: _Planes | None
    solid: npt.NDArray[np.bool_]

    @staticmethod
    def of(h: MjHandles) -> _ModelFacts:
        m, d = h.model, h.data
        alpha = m.geom_rgba[:, 3].copy()
        if m.nmat:
            with_material = m.geom_matid >= 0
            alpha[with_material] = m.mat_rgba[m.geom_matid[with_material], 3]
        visible = alpha != 0
        kind = m.geom_type
        plane = kind == mujoco.mjtGeom.mjGEOM_PLANE
        ids = np.flatnonzero(plane & visible)
        level = np.all(d.geom_xmat[ids] == np.eye(3).reshape(-1), axis=1) & (m.geom_bodyid[ids] == 0)
        planes = None
        if level.all() and not np.any(kind == mujoco.mjtGeom.mjGEOM_HFIELD):
            size = np.where(m.geom_size[ids, :2] > 0, m.geom_size[ids, :2], np.inf)
            centre = d.geom_xpos[ids, :2]
            z = d.geom_xpos[ids, 2]
            planes = _Planes(
                [
                    _Level.of(float(zl), ids[at].astype(np.int32), (centre - size)[at], (centre + size)[at])
                    for zl in sorted(set(z.tolist()), key=z.tolist().index)
                    for at in [z == zl]
                ]
            )
        return _ModelFacts(generation=h.generation, planes=planes, solid=visible & ~plane)
