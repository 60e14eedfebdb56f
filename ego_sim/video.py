"""``--video``: what the car saw and did, one frame per camera frame.

Left: the camera image with the detected lane borders (green) and the
borders the steering law wants to see (cyan). Right: a top-down view of the
road around the ego with its tracks (lidar clusters as tracked, orange
boxes; their velocity as a line), and the current behavior and perceived
state written on it. Written with OpenCV's ``mp4v`` codec.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from ego_sim.errors import UserError
from ego_sim.geometry.camera import Line, horizon_row, u_at_row
from ego_sim.observe import Observation
from ego_sim.sensors.camera import Camera
from ego_sim.types import CameraFrame, CameraSpec, EgoPose, RoadGeometry

TOPDOWN_SPAN_M = 60.0
"""Road length the top-down view covers [m]."""


class VideoRecorder:
    """Writes the side-by-side video.

    Args:
        path: the .mp4 to write.
        camera: the ego's camera (frames and top-down renders come from it).
        road: for the top-down view's scale.
        fps: frames per second of the file (the camera rate plays it in real time).
    """

    def __init__(self, path: Path, camera: Camera, road: RoadGeometry, fps: float) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.camera = camera
        self.road = road
        spec = camera.spec
        self.cam_w, self.cam_h = spec.width_px, spec.height_px
        self.top_w, self.top_h = 2 * spec.width_px, spec.height_px
        size = (self.cam_w + self.top_w, self.cam_h)
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), float(fps), size)
        if not self._writer.isOpened():
            raise UserError("OpenCV cannot write this video file", where=self.path, hint="use a .mp4 path")
        self.frames = 0

    def add(
        self, obs: Observation, desired: Sequence[Line], pose: EgoPose, frame: CameraFrame | None, text: str
    ) -> None:
        """One video frame: the camera ``frame`` the lanes came from (None: render a clean one now)."""
        estimate, tracks = obs.lane_estimate, obs.tracks
        image = None if frame is None else frame.image
        spec = self.camera.spec
        cam = (self.camera.render() if image is None else image).copy()
        for line, colour in ((estimate.left, (0, 255, 0)), (estimate.right, (0, 255, 0))):
            if line is not None:
                _draw_line(cam, line, spec, colour)
        for line in desired:
            _draw_line(cam, line, spec, (0, 255, 255))
        centre_x = pose.x_m + TOPDOWN_SPAN_M / 4
        top = self.camera.render_topdown(self.top_w, self.top_h, centre_x, TOPDOWN_SPAN_M)
        scale = self.top_w / TOPDOWN_SPAN_M  # [px/m]
        c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)

        def to_px(x_m: float, y_m: float) -> tuple[int, int]:
            return (
                round(self.top_w / 2 + (x_m - centre_x) * scale),
                round(self.top_h / 2 - (y_m - self.road.center_y_m) * scale),
            )

        for t in tracks:
            wx, wy = pose.x_m + c * t.x_m - s * t.y_m, pose.y_m + s * t.x_m + c * t.y_m
            u, v = to_px(wx, wy)
            half_l, half_w = round(2.25 * scale), round(0.9 * scale)
            cv2.rectangle(top, (u - half_l, v - half_w), (u + half_l, v + half_w), (255, 140, 0), 1)
            vx_abs = t.vx_mps + pose.speed_mps
            cv2.line(
                top, (u, v), (u + round(vx_abs * scale * 0.5), v - round(t.vy_mps * scale * 0.5)), (255, 140, 0), 1
            )
        cv2.putText(top, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        side_by_side = np.concatenate([cam, top], axis=1)
        self._writer.write(cv2.cvtColor(side_by_side, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        self._writer.release()


def _draw_line(image: npt.NDArray[np.uint8], line: Line, spec: CameraSpec, colour: tuple[int, int, int]) -> None:
    """Draw an image line (geometry.camera's convention) between the horizon and the bottom row."""
    v_top = max(horizon_row(spec), 0.0)
    v_bottom = float(spec.height_px - 1)
    u1, u2 = u_at_row(line, v_top, spec), u_at_row(line, v_bottom, spec)
    if all(math.isfinite(u) and abs(u) < 1e5 for u in (u1, u2)):
        cv2.line(image, (round(u1), round(v_top)), (round(u2), round(v_bottom)), colour, 1, cv2.LINE_AA)
