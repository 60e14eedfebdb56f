"""The ego car's RGB camera: MuJoCo's offscreen renderer, plus the paper's Gaussian pixel noise.

Projection, exactly the ideal pinhole of :class:`~ego_sim.types.CameraSpec`
(what lane perception assumes):

* the camera sits at ``(spec.x_m, 0, spec.z_m)`` in the ego frame; its optical
  axis points forward, pitched down by ``spec.pitch_down_rad``; image x runs
  to the car's right, image y downwards; no roll;
* the focal length is ``f = (height_px / 2) / tan(fovy_deg / 2)`` [px] on both
  axes (MuJoCo's ``fovy`` is the *vertical* field of view; pixels are square);
* the principal point is the image centre: a point at camera coordinates
  (X right, Y down, Z forward) lands at ``u = width_px/2 + f X/Z``,
  ``v = height_px/2 + f Y/Z``, where pixel (row i, column j) covers
  ``j <= u < j+1`` and ``i <= v < i+1`` (row 0 is the top of the image).

The camera rides on the chassis, so it pitches and rolls with it (well under
a milliradian on a flat road for this car). It does not see the ego car's own
geoms (MuJoCo geom group 3): it sits in the roof line, where it would see the
roof from inside.

Noise: each channel of each pixel gets ``round(N(0, sigma^2))`` with
``sigma = spec.noise_std_frac * 255``, then the result is clipped to [0, 255].
Because the rendered value is an integer, ``round(p + sigma z) = p + round(sigma z)``:
the integer noise is drawn from its exact discrete distribution by inverse CDF on
16-bit uniforms (probabilities resolved to 2^-16; tails beyond about 4.3 sigma,
a probability of 2e-5, are cut). That is about 5x cheaper than drawing floats.
The uniforms are the camera stream's raw 64-bit words, each read as four 16-bit
codes (little-endian): for a PCG64 stream and a frame whose value count is a
multiple of 4 (320x240x3 is), exactly what ``integers(0, 2**16, dtype=uint16)``
draws, at half its cost (NumPy fills a full-range uint16 from the low then the
high half of each 32-bit draw, and each 64-bit word gives two of those).

Rendering headless needs an OpenGL context: ``MUJOCO_GL=egl`` (the default
here when unset) uses EGL with Mesa's CPU rasteriser (llvmpipe). The scene is
compiled without multisampling and without shadows, the two things that
make Mesa slow, and with one quad per box face (see ``bench/sensors_render.py``).
Mesa draws when the pixels are read or the queue is flushed: ``mjr_render`` only queues
the geoms (about 0.1 ms), ``mjr_readPixels`` waits for the rasteriser. So :meth:`Camera.capture`
flushes right after ``mjr_render`` and draws the frame's noise (which does not depend on the
image) while Mesa's threads rasterise: the read then waits about 0.08 ms instead of 0.39 ms
(``bench/sensors_render.py``); the frame and the noise are the same bits. Its thread count
(``LP_NUM_THREADS``, default one per CPU) is left to the user: at 320x240 no
setting measured faster, and the frames are the same bits with any of them.
"""

from __future__ import annotations

import functools
import gc
import math
import os
import sys
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError
from ego_sim.types import CameraFrame, CameraSpec
from ego_sim.world.scene import GROUP_EGO, GROUP_GROUND, GROUP_MARKING, GROUP_TRAFFIC
from ego_sim.world.world import MjHandles, World

_INSTALL_HINT = (
    "set MUJOCO_GL=egl (headless) and install EGL with Mesa's software renderer: "
    "apt-get install libegl1 libgl1-mesa-dri"
)
_TOPDOWN_HEIGHT_M = 60.0  # the top-down camera's height above the road [m]
_TAKE_CHUNK = 1 << 16
"""Noise codes looked up per ``np.take`` call (a 320x240 frame in four: 0.22 -> 0.17 ms, CPU)."""


def _gl_context_class() -> Any:
    """MuJoCo's GL context class for the backend MUJOCO_GL names (EGL when unset)."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower() or "egl"
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend in ("glfw", "glx"):
            from mujoco.glfw import GLContext
        else:
            raise UserError(
                f"MUJOCO_GL={backend} cannot render the camera offscreen", where="camera", hint=_INSTALL_HINT
            )
    except (ImportError, AttributeError, OSError) as exc:
        # PyOpenGL reports a missing GL library as any of these, at import time.
        raise UserError(
            f"cannot load MuJoCo's {backend} rendering backend ({_first_line(exc)})", where="camera", hint=_INSTALL_HINT
        ) from None
    return GLContext


@functools.cache
def _gl() -> Any:
    """PyOpenGL's GL module (MuJoCo's EGL and OSMesa backends are built on PyOpenGL)."""
    from OpenGL import GL

    return GL


def _ignore_unraisable(_: Any) -> None:
    """A ``sys.unraisablehook`` that drops the report."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class _Offscreen:
    """One GL context with one MuJoCo render context of a fixed size, rendering one camera."""

    def __init__(self, handles: MjHandles, width_px: int, height_px: int, camera_id: int, groups: tuple[int, ...]):
        gl_class = _gl_context_class()
        m = handles.model
        failure = None
        hook, sys.unraisablehook = sys.unraisablehook, _ignore_unraisable
        try:
            try:
                self._gl = gl_class(width_px, height_px)
                self._gl.make_current()
                # MuJoCo sizes the offscreen framebuffer from these when it makes the context.
                m.vis.global_.offwidth = width_px
                m.vis.global_.offheight = height_px
                self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_50)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
            except UserError:
                raise
            except Exception as exc:  # EGL/GL failures come as several exception types from PyOpenGL and MuJoCo
                failure = _first_line(exc)
            if failure is not None:
                # A GL context whose constructor failed raises again from its __del__ (seen with
                # mujoco 4.1's osmesa GLContext: free() reads an attribute __init__ never set):
                # collect it now, while that second, meaningless report is muted.
                gc.collect()
        finally:
            sys.unraisablehook = hook
        if failure is not None:
            raise UserError(f"cannot start MuJoCo's offscreen renderer ({failure})", where="camera", hint=_INSTALL_HINT)
        self.generation = handles.generation
        self._model = m
        self._scene = mujoco.MjvScene(m, maxgeom=m.ngeom + 16)
        # Fog, haze, shadows and reflections off: none of them is in this scene's look.
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_FOG,
            mujoco.mjtRndFlag.mjRND_HAZE,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
        ):
            self._scene.flags[flag] = 0
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        for g in groups:
            self._option.geomgroup[g] = 1
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = camera_id
        self._rect = mujoco.MjrRect(0, 0, width_px, height_px)
        self._buffer = np.empty((height_px, width_px, 3), dtype=np.uint8)

    def render(self, data: mujoco.MjData) -> npt.NDArray[np.uint8]:
        """The frame, row 0 at the top (a view into a buffer reused by the next call)."""
        self.draw(data)
        return self.read()

    def draw(self, data: mujoco.MjData) -> None:
        """Start drawing the frame: Mesa's rasteriser threads work on it until :meth:`read` waits for them."""
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self._model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        mujoco.mjr_render(self._rect, self._scene, self._con)
        _gl().glFlush()  # Mesa queues the draw calls until a flush or a read

    def read(self) -> npt.NDArray[np.uint8]:
        """The frame :meth:`draw` started, row 0 at the top (a view into a buffer reused by the next call)."""
        mujoco.mjr_readPixels(self._buffer, None, self._rect, self._con)
        return self._buffer[::-1]  # OpenGL's rows run bottom to top

    def close(self) -> None:
        if self._gl is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._gl = None


@functools.lru_cache(maxsize=8)
def _noise_table(sigma: float) -> npt.NDArray[np.int16]:
    """Inverse CDF of round(N(0, sigma^2)) on 2^16 equally likely 16-bit codes."""
    n = 1 << 16
    k_max = math.ceil(6 * sigma) + 1
    ks = np.arange(-k_max, k_max + 1)
    # P(round(sigma z) <= k) = Phi((k + 0.5) / sigma)
    cdf = np.array([0.5 * (1 + math.erf((k + 0.5) / (sigma * math.sqrt(2)))) for k in ks])
    upper = np.rint(cdf * n).astype(np.int64)  # codes below upper[k] map to k or less
    codes = np.arange(n)
    table = ks[np.searchsorted(upper, codes, side="right")]
    return table.astype(np.int16)


def _camera_quat(pitch_down_rad: float) -> npt.NDArray[np.float64]:
    """Orientation of the ego camera in the chassis frame (MuJoCo cameras look along their -z, +y up)."""
    s, c = math.sin(pitch_down_rad), math.cos(pitch_down_rad)
    x_axis = np.array([0.0, -1.0, 0.0])  # image right = the car's right
    y_axis = np.array([s, 0.0, c])  # image up
    z_axis = np.cross(x_axis, y_axis)  # = -(optical axis)
    mat = np.column_stack([x_axis, y_axis, z_axis]).reshape(-1)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, mat)
    return quat


class Camera:
    """The ego's RGB camera.

    Args:
        world: the world whose ego car carries the camera. Several cameras may share a world:
            each mounts the world's one ego camera from its own spec before it renders.
        spec: size, field of view, mount and noise.
        rng: the episode's camera stream; each frame draws from it.

    Raises:
        UserError: when no OpenGL context can be made (names ``MUJOCO_GL`` and the packages).
    """

    def __init__(self, world: World, spec: CameraSpec, rng: np.random.Generator) -> None:
        if spec.width_px < 1 or spec.height_px < 1 or not 0 < spec.fovy_deg < 180:
            raise UserError(f"bad camera size or field of view {spec}", where="camera")
        if not spec.noise_std_frac >= 0:
            raise UserError(f"camera noise std {spec.noise_std_frac} must be >= 0", where="camera")
        self.world = world
        self.spec = spec
        self._rng = rng
        self._sigma = spec.noise_std_frac * 255.0
        self._table = _noise_table(round(self._sigma, 9)) if self._sigma > 0 else None
        self._noisy = np.empty((spec.height_px, spec.width_px, 3), dtype=np.int16)
        self._quat = _camera_quat(spec.pitch_down_rad)
        self._view: _Offscreen | None = None
        self._topdown: dict[tuple[int, int], _Offscreen] = {}
        self._open()

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw the next frames' noise from ``rng`` (another episode's camera stream); the GL context stays."""
        self._rng = rng

    @property
    def focal_px(self) -> float:
        """The pinhole's focal length [px], equal on both axes."""
        return (self.spec.height_px / 2) / math.tan(math.radians(self.spec.fovy_deg) / 2)

    def _open(self) -> tuple[MjHandles, _Offscreen]:
        h = self.world._mj()
        if self._view is not None:
            self._view.close()
        s = self.spec
        groups = (GROUP_GROUND, GROUP_MARKING, GROUP_TRAFFIC)
        self._view = _Offscreen(h, s.width_px, s.height_px, h.ego_camera_id, groups)
        return h, self._view

    def _handles(self) -> tuple[MjHandles, _Offscreen]:
        """The world's handles and the camera's renderer, rebuilt when the world recompiled its model."""
        h = self.world._mj()
        view = self._view
        if view is None or view.generation != h.generation:
            for old in self._topdown.values():
                old.close()
            self._topdown.clear()
            return self._open()
        return h, view

    def _mount(self, h: MjHandles) -> None:
        """Put the model's ego camera where this spec says (another Camera on the world may have moved it)."""
        m, s, cid = h.model, self.spec, h.ego_camera_id
        m.cam_pos[cid] = (s.x_m, 0.0, s.z_m)
        m.cam_quat[cid] = self._quat
        m.cam_fovy[cid] = s.fovy_deg
        mujoco.mj_camlight(m, h.data)

    def render(self) -> npt.NDArray[np.uint8]:
        """The noiseless frame now, (height, width, 3) uint8 (a fresh array)."""
        h, view = self._handles()
        self._mount(h)
        return view.render(h.data).copy()

    def capture(self, time_s: float) -> CameraFrame:
        """A frame with the paper's noise, stamped ``time_s`` [s]."""
        h, view = self._handles()
        self._mount(h)
        view.draw(h.data)
        if self._table is None:
            return CameraFrame(time_s=time_s, image=view.read().copy())
        # The noise does not depend on the image: drawn while Mesa's threads rasterise the frame.
        noisy = self._noisy
        n = noisy.size
        codes = self._rng.bit_generator.random_raw(-(-n // 4)).view(np.uint16)[:n]
        # mode="wrap": every 16-bit code is in range of the 2^16-entry table, so wrapping never
        # happens, and NumPy skips its per-index bounds check (0.26 -> 0.18 ms a frame). In pieces:
        # take converts its indices to a temporary intp array, which then stays in the cache.
        flat = noisy.reshape(-1)
        for i in range(0, n, _TAKE_CHUNK):
            np.take(self._table, codes[i : i + _TAKE_CHUNK], out=flat[i : i + _TAKE_CHUNK], mode="wrap")
        noisy += view.read()
        np.clip(noisy, 0, 255, out=noisy)
        return CameraFrame(time_s=time_s, image=noisy.astype(np.uint8))

    def render_topdown(self, width_px: int, height_px: int, center_x_m: float, span_m: float) -> npt.NDArray[np.uint8]:
        """A noiseless orthographic view straight down on the road, for videos.

        The image's x runs along +x of the world (the driving direction), its top is +y
        (the left of the road); ``span_m`` [m] is the width the image covers, centred at
        ``center_x_m`` [m] and on the road's centre line. The ego car is drawn.
        """
        if width_px < 1 or height_px < 1 or not span_m > 0:
            raise UserError(f"bad top-down view {width_px}x{height_px} px over {span_m} m", where="render_topdown")
        h, _ = self._handles()
        key = (int(width_px), int(height_px))
        view = self._topdown.get(key)
        if view is None:
            view = _Offscreen(
                h, key[0], key[1], h.topdown_camera_id, (GROUP_GROUND, GROUP_MARKING, GROUP_TRAFFIC, GROUP_EGO)
            )
            self._topdown[key] = view
        m, tid = h.model, h.topdown_camera_id
        m.cam_pos[tid] = (center_x_m, self.world.road.center_y_m, _TOPDOWN_HEIGHT_M)
        m.cam_fovy[tid] = span_m * height_px / width_px  # an orthographic camera's fovy is its height [m]
        mujoco.mj_camlight(m, h.data)
        return view.render(h.data).copy()

    def close(self) -> None:
        """Free the GL contexts (also done at interpreter exit)."""
        for view in self._topdown.values():
            view.close()
        self._topdown.clear()
        if self._view is not None:
            self._view.close()
            self._view = None

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
