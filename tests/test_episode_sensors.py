"""Whole episodes on the ego's own camera and lidar (real MuJoCo rendering and ray casting)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import av
import pytest
from conftest import RunTwice

from ego_sim.episode import run_episode
from ego_sim.paths import DEFAULT_RULES
from ego_sim.spec import EpisodeSpec
from ego_sim.types import CONFIG_REGIONS

pytestmark = pytest.mark.slow


def _spec(config: str, band: str, seed: int, **kw: object) -> EpisodeSpec:
    return EpisodeSpec(config=config, band=band, seed=seed, perception="sensors", rules=DEFAULT_RULES, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("config", "band", "ideal"), [("FTFT", "slow", "overtaking"), ("FFTT", "fast", "keep_distance")]
)
def test_sensors_choose_table_1_and_drive_safely(config: str, band: str, ideal: str, tmp_path: Path) -> None:
    trace = tmp_path / "trace.csv"
    r = run_episode(_spec(config, band, seed=4, duration_s=14.0, trace_path=trace))
    assert r.chosen_action == ideal
    assert r.crash is None
    assert r.end_reason == "duration"
    assert r.occupancy_accuracy is not None
    assert r.occupancy_accuracy >= 0.99
    per_region = [getattr(r, f"occupancy_accuracy_{k}") for k in CONFIG_REGIONS]
    assert min(per_region) >= 0.97
    assert sum(per_region) / 4 == pytest.approx(r.occupancy_accuracy)
    assert r.velocity_rmse_mps is not None
    assert r.velocity_rmse_mps < 0.5
    header = trace.read_text().splitlines()[0].split(",")
    assert {"perceived_state", "e_rho_px", "e_theta_rad", "tracks"} <= set(header)


def test_sensors_same_seed_same_trace(run_twice: RunTwice) -> None:
    outs, traces = run_twice(["--config", "FTTT", "--band", "fast", "--seed", "5", "--duration", "3"])
    assert outs[0] == outs[1]
    assert traces[0] == traces[1]


def test_video_has_one_frame_per_camera_frame(tmp_path: Path) -> None:
    video = tmp_path / "v.mp4"
    run_episode(_spec("FTFT", "fast", seed=1, duration_s=2.0, video_path=video))
    with av.open(str(video)) as f:
        stream = f.streams.video[0]
        assert stream.codec_context.name == "h264"  # Chromium refuses MPEG-4 Part 2 (OpenCV's mp4v)
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert (stream.width, stream.height) == (2 * 3 * 320, 2 * 240)  # camera | top-down, at twice the size
        frames = sum(1 for _ in f.decode(video=0))
    assert frames == 20  # 2 s of a 10 Hz camera


def test_no_gl_is_one_clear_line() -> None:
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    proc = subprocess.run(
        [sys.executable, "-m", "ego_sim", "run", "--config", "TTTT", "--duration", "1"],
        env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "MUJOCO_GL" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr
