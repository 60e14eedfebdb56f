"""``--video``: what the car saw and did, one frame per camera frame, as an MP4 a browser plays.

Left: the camera image with the detected lane borders (green) and the borders the steering
law wants to see (cyan). Right: a top-down view of the road around the ego with its tracks
(orange boxes, each with a line to where it will be in :data:`VELOCITY_LOOKAHEAD_S`), the
time, behavior and perceived state on top and a legend below.

The file is H.264 in an MP4 container, 4:2:0 chroma (``yuv420p``), the one combination every
browser plays: Chromium refuses MPEG-4 Part 2 (OpenCV's ``mp4v``). It is encoded with the
libx264 that PyAV's wheels ship, so no system FFmpeg is needed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from ego_sim import vtypes
from ego_sim.errors import UserError
from ego_sim.geometry.camera import Line, horizon_row, u_at_row
from ego_sim.observe import Observation
from ego_sim.types import CameraFrame, CameraSpec, EgoPose, RoadGeometry

Image = npt.NDArray[np.uint8]
RGB = tuple[int, int, int]

TOPDOWN_SPAN_M = 60.0
"""Road length the top-down view covers [m]."""

VELOCITY_LOOKAHEAD_S = 0.5
"""A track's velocity line ends where the car will be after this time [s]."""

DETECTED: RGB = (0, 230, 0)
DESIRED: RGB = (0, 230, 230)
TRACKED: RGB = (255, 140, 0)
LEGEND: tuple[tuple[str, RGB, str], ...] = (
    ("line", DETECTED, "lane borders the camera found"),
    ("line", DESIRED, "lane borders steering aims for"),
    ("box", TRACKED, "car as tracked"),
    ("line", TRACKED, f"where it is in {VELOCITY_LOOKAHEAD_S:g} s"),
)
"""The legend drawn on every frame: (swatch kind, colour, label)."""

_FONT = cv2.FONT_HERSHEY_SIMPLEX


class H264Writer:
    """Writes RGB frames to an H.264 ``.mp4`` (yuv420p) browsers play.

    The first frame sets the size; odd widths and heights are padded by one pixel (4:2:0
    needs even sizes). Same frames, same bytes: x264 runs single-threaded with fixed settings.

    Args:
        path: the ``.mp4`` to write (its folder is made).
        fps: frames per second [Hz].
        crf: x264's constant rate factor (lower: better and larger). x264's default is 23; 26 halves
            the file (the camera's pixel noise costs most of the bits) and still shows every line.

    Raises:
        UserError: the path does not end in ``.mp4`` or cannot be written.
    """

    def __init__(self, path: Path, fps: float, *, crf: int = 26) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise UserError("videos are written as H.264 MP4", where=self.path, hint="use a .mp4 path")
        if not fps > 0:
            raise UserError(f"a video needs a positive frame rate, got {fps}", where=self.path)
        self.fps = Fraction(fps).limit_denominator(1001)
        self.crf = crf
        self.frames = 0
        self.size: tuple[int, int] | None = None  # (width, height) [px] once the first frame came
        self._container: Any = None
        self._stream: Any = None

    def _open(self, width: int, height: int) -> None:
        import av  # PyAV: only this module encodes video

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # faststart puts the index at the file's head, so a browser starts playing before the end arrives.
            container = av.open(str(self.path), mode="w", format="mp4", options={"movflags": "+faststart"})
        except (OSError, av.FFmpegError) as exc:
            raise UserError(f"cannot write the video: {exc}", where=self.path) from None
        stream = container.add_stream("libx264", rate=self.fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"crf": str(self.crf), "preset": "veryfast", "threads": "1"}
        self._container, self._stream, self.size = container, stream, (width, height)

    def write(self, rgb: Image) -> None:
        """Append one frame (height x width x 3, uint8, RGB)."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"a video frame is HxWx3 uint8 RGB, got {rgb.shape} {rgb.dtype}")
        h, w = rgb.shape[:2]
        even = (w + w % 2, h + h % 2)
        if self.size is None:
            self._open(*even)
        elif even != self.size:
            raise ValueError(f"frame {self.frames} is {w}x{h} px, the video is {self.size[0]}x{self.size[1]}")
        if even != (w, h):
            rgb = np.pad(rgb, ((0, even[1] - h), (0, even[0] - w), (0, 0)), mode="edge")
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24").reformat(format="yuv420p")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and finish the file (a video without frames is not written)."""
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None

    def __enter__(self) -> H264Writer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class VideoCamera(Protocol):
    """What the recorder needs of a camera (``ego_sim.sensors.camera.Camera`` is one)."""

    @property
    def spec(self) -> CameraSpec: ...

    def render(self) -> Image: ...

    def render_topdown(self, width_px: int, height_px: int, center_x_m: float, span_m: float) -> Image: ...


class VideoRecorder:
    """Writes the side-by-side video: camera with lane lines | top-down with tracks, caption and legend.

    Args:
        path: the ``.mp4`` to write.
        camera: a camera in the world (clean renders and top-down views come from it).
        road: for the top-down view's scale.
        fps: frames per second of the file (the camera rate plays it in real time) [Hz].
        scale: output pixels per camera pixel; 2 makes a 320x240 camera a 1920x480 video
            whose text and lines stay legible in a browser.
        car: the other cars' vehicle type: a track's box in the top-down view has its size
            (default: SUMO's ``car`` type).
    """

    def __init__(
        self,
        path: Path,
        camera: VideoCamera,
        road: RoadGeometry,
        fps: float,
        *,
        scale: int = 2,
        car: vtypes.VehicleType | None = None,
    ) -> None:
        if scale < 1:
            raise ValueError(f"scale must be >= 1, got {scale}")
        self.camera = camera
        self.car = car or vtypes.car()
        self.road = road
        self.scale = scale
        self._writer = H264Writer(path, fps)
        spec = camera.spec
        self.cam_w, self.cam_h = spec.width_px * scale, spec.height_px * scale
        self.top_w, self.top_h = 2 * self.cam_w, self.cam_h

    @property
    def path(self) -> Path:
        return self._writer.path

    @property
    def frames(self) -> int:
        return self._writer.frames

    def add(
        self, obs: Observation, desired: Sequence[Line], pose: EgoPose, frame: CameraFrame | None, text: str
    ) -> None:
        """One video frame: the camera ``frame`` the lanes came from (None: render a clean one now)."""
        self._writer.write(self.compose(obs, desired, pose, frame, text))

    def compose(
        self, obs: Observation, desired: Sequence[Line], pose: EgoPose, frame: CameraFrame | None, text: str
    ) -> Image:
        """The frame :meth:`add` writes, as an RGB image (height x width x 3)."""
        spec, k = self.camera.spec, self.scale
        image = self.camera.render() if frame is None else frame.image
        cam: Image = np.array(cv2.resize(image, (self.cam_w, self.cam_h), interpolation=cv2.INTER_LINEAR), np.uint8)
        estimate = obs.lane_estimate
        for line in (estimate.left, estimate.right):
            if line is not None:
                _draw_line(cam, line, spec, DETECTED, k)
        for line in desired:
            _draw_line(cam, line, spec, DESIRED, k)
        centre_x = pose.x_m + TOPDOWN_SPAN_M / 4
        top = self.camera.render_topdown(self.top_w, self.top_h, centre_x, TOPDOWN_SPAN_M).copy()
        px_per_m = self.top_w / TOPDOWN_SPAN_M
        c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
        half_l, half_w = round(self.car.length_m / 2 * px_per_m), round(self.car.width_m / 2 * px_per_m)
        for t in obs.tracks:
            wx, wy = pose.x_m + c * t.x_m - s * t.y_m, pose.y_m + s * t.x_m + c * t.y_m
            u = round(self.top_w / 2 + (wx - centre_x) * px_per_m)
            v = round(self.top_h / 2 - (wy - self.road.center_y_m) * px_per_m)
            cv2.rectangle(top, (u - half_l, v - half_w), (u + half_l, v + half_w), TRACKED, k, cv2.LINE_AA)
            ahead = VELOCITY_LOOKAHEAD_S * px_per_m
            end = (u + round((t.vx_mps + pose.speed_mps) * ahead), v - round(t.vy_mps * ahead))
            cv2.line(top, (u, v), end, TRACKED, k, cv2.LINE_AA)
        caption_px = max(12, self.top_h // 24)  # 20 px of cap height in a 480 px video
        _caption(top, text, caption_px)
        _legend(top, max(10, self.top_h // 32))
        return np.concatenate([cam, top], axis=1)

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def _draw_line(image: Image, line: Line, spec: CameraSpec, colour: RGB, scale: int) -> None:
    """Draw an image line (geometry.camera's convention, camera pixels) between the horizon and the bottom row."""
    v_top = max(horizon_row(spec), 0.0)
    v_bottom = float(spec.height_px - 1)
    u1, u2 = u_at_row(line, v_top, spec), u_at_row(line, v_bottom, spec)
    if all(math.isfinite(u) and abs(u) < 1e5 for u in (u1, u2)):
        p1 = (round(u1 * scale), round(v_top * scale))
        p2 = (round(u2 * scale), round(v_bottom * scale))
        cv2.line(image, p1, p2, colour, 2 if scale > 1 else 1, cv2.LINE_AA)


def _text_scale(height_px: int, thickness: int) -> float:
    return float(cv2.getFontScaleFromHeight(_FONT, height_px, thickness))


def _shade(image: Image, x0: int, y0: int, x1: int, y1: int) -> None:
    """Darken a box so white text on it reads over grass, road and cars alike."""
    x0, y0 = max(x0, 0), max(y0, 0)
    box = image[y0:y1, x0:x1]
    box[:] = (box.astype(np.uint16) * 2 // 7).astype(np.uint8)


def _caption(image: Image, text: str, height_px: int) -> None:
    """White text on a dark strip across the top."""
    thickness = 2 if height_px >= 16 else 1
    size = _text_scale(height_px, thickness)
    pad = height_px // 2
    _shade(image, 0, 0, image.shape[1], height_px + 2 * pad)
    cv2.putText(image, text, (pad, height_px + pad), _FONT, size, (255, 255, 255), thickness, cv2.LINE_AA)


def _legend(image: Image, height_px: int) -> None:
    """The lines and boxes explained, in a dark box at the bottom left."""
    thickness = 2 if height_px >= 14 else 1
    size = _text_scale(height_px, thickness)
    row, swatch, pad = round(height_px * 1.7), 2 * height_px, height_px // 2
    widths = [cv2.getTextSize(label, _FONT, size, thickness)[0][0] for _, _, label in LEGEND]
    w, h = pad * 3 + swatch + max(widths), pad * 2 + row * len(LEGEND)
    y0 = image.shape[0] - h
    _shade(image, 0, y0, w, image.shape[0])
    for i, (kind, colour, label) in enumerate(LEGEND):
        y = y0 + pad + i * row + row // 2  # the row's middle
        x = pad
        if kind == "box":
            cv2.rectangle(image, (x, y - height_px // 2), (x + swatch, y + height_px // 2), colour, thickness)
        else:
            cv2.line(image, (x, y), (x + swatch, y), colour, thickness + 1, cv2.LINE_AA)
        x_text = x + swatch + pad
        cv2.putText(image, label, (x_text, y + height_px // 2), _FONT, size, (255, 255, 255), thickness, cv2.LINE_AA)
