"""The video file: H.264 a browser plays, and an overlay a person can read.

The episode-level test (one frame per camera frame, real MuJoCo camera) is in
test_episode_sensors.py; the browser plays one in test_report.py.
"""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest

from ego_sim.errors import UserError
from ego_sim.observe import Observation
from ego_sim.types import CameraSpec, EgoPose, LaneEstimate, RoadGeometry, Track
from ego_sim.video import DESIRED, DETECTED, LEGEND, TRACKED, H264Writer, VideoRecorder


def write_frames(path: Path, width: int, height: int, n: int) -> None:
    with H264Writer(path, fps=10.0) as w:
        for i in range(n):
            w.write(np.full((height, width, 3), (40 + 10 * i, 120, 200), dtype=np.uint8))


def test_writer_makes_h264_yuv420p_with_even_size(tmp_path: Path) -> None:
    video = tmp_path / "sub" / "odd.mp4"
    write_frames(video, 101, 75, 7)  # odd sizes: 4:2:0 needs even ones
    with av.open(str(video)) as f:
        stream = f.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert (stream.width, stream.height) == (102, 76)
        assert stream.average_rate == 10
        frames = [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]
    assert len(frames) == 7
    # Lossy, but a flat colour comes back within a few levels.
    assert frames[3][30:40, 40:60].mean(axis=(0, 1)) == pytest.approx((70, 120, 200), abs=4)


def test_same_frames_same_bytes(tmp_path: Path) -> None:
    write_frames(tmp_path / "a.mp4", 64, 48, 5)
    write_frames(tmp_path / "b.mp4", 64, 48, 5)
    assert (tmp_path / "a.mp4").read_bytes() == (tmp_path / "b.mp4").read_bytes()


def test_writer_refuses_other_containers_and_changing_sizes(tmp_path: Path) -> None:
    with pytest.raises(UserError, match=r"H\.264 MP4"):
        H264Writer(tmp_path / "v.avi", fps=10.0)
    with H264Writer(tmp_path / "v.mp4", fps=10.0) as w:
        w.write(np.zeros((48, 64, 3), np.uint8))
        with pytest.raises(ValueError, match="64x48"):
            w.write(np.zeros((50, 64, 3), np.uint8))
        with pytest.raises(ValueError, match="uint8 RGB"):
            w.write(np.zeros((48, 64), np.uint8))


class FlatCamera:
    """A camera over a uniform grey world: the overlay is all there is to see."""

    spec = CameraSpec()

    def render(self) -> np.ndarray:
        return np.full((self.spec.height_px, self.spec.width_px, 3), 90, np.uint8)

    def render_topdown(self, width_px: int, height_px: int, center_x_m: float, span_m: float) -> np.ndarray:
        return np.full((height_px, width_px, 3), 90, np.uint8)


def colour_pixels(image: np.ndarray, colour: tuple[int, int, int]) -> int:
    return int(np.all(np.abs(image.astype(int) - colour) <= 12, axis=2).sum())


def test_overlay_has_a_legible_caption_and_a_legend(tmp_path: Path) -> None:
    road = RoadGeometry(edge_id="road", x_start_m=0.0, x_end_m=3000.0, lane_center_y_m=(-1.75, 1.75), lane_width_m=3.5)
    pose = EgoPose(100.0, -1.75, 0.0, 8.0, 0.0, 4.5, 1.8)
    obs = Observation(
        lane_estimate=LaneEstimate(time_s=1.0, left=None, right=None),
        tracks=(Track(id=1, x_m=12.0, y_m=0.0, vx_mps=-3.0, vy_mps=0.0, age_s=1.0),),
        lanes_new=True,
        cars_new=True,
    )
    with VideoRecorder(tmp_path / "v.mp4", FlatCamera(), road, fps=10.0) as rec:
        image = rec.compose(obs, [], pose, None, "t=1.0s  keep_distance (follow)  state FTTT")
        rec.add(obs, [], pose, None, "t=1.1s")
    assert image.shape == (480, 1920, 3)  # twice the 320x240 camera, beside a top-down view twice as wide
    top = image[:, 640:]
    # The caption's letters are at least 16 px tall (OpenCV's 0.45 scale before: 9 px).
    rows = np.flatnonzero((top[:60] > 240).all(axis=2).any(axis=1))
    assert rows.size > 0
    assert rows[-1] - rows[0] + 1 >= 16
    # The legend, bottom left: a swatch of each colour and white text beside it.
    legend = top[-len(LEGEND) * 30 - 20 :, :400]
    for colour in (DETECTED, DESIRED, TRACKED):
        assert colour_pixels(legend, colour) > 40, colour
    assert colour_pixels(legend, (255, 255, 255)) > 500
    # The track is drawn on the top-down view, above the legend.
    assert colour_pixels(top[: 480 - legend.shape[0]], TRACKED) > 100
    with av.open(str(tmp_path / "v.mp4")) as f:
        assert f.streams.video[0].frames == 1
