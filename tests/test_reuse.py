"""A campaign worker's episodes on the world and sensors it kept (``ego_sim.episode.Reuse``): each is the
episode a fresh process plays, bit for bit (real SUMO, MuJoCo, rendering and ProbLog)."""

from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path

import numpy as np
import pytest

from ego_sim.campaign.worker import WALL_CLOCK_COLUMNS
from ego_sim.episode import Reuse, run_episode
from ego_sim.paths import DEFAULT_RULES
from ego_sim.result import EpisodeResult
from ego_sim.spec import EpisodeSpec

pytestmark = pytest.mark.slow


def _spec(config: str, band: str, seed: int, perception: str, trace: Path) -> EpisodeSpec:
    return EpisodeSpec(
        config=config, band=band, seed=seed, perception=perception, duration_s=3.0, rules=DEFAULT_RULES,
        trace_path=trace,
    )  # type: ignore[arg-type]  # fmt: skip


def _run(spec: EpisodeSpec, reuse: Reuse | None) -> tuple[dict[str, object], bytes, bytes]:
    """The episode's row without its wall-clock columns, its trace and its decision trace."""
    r: EpisodeResult = run_episode(spec, reuse=reuse)
    assert not str(r.end_reason).startswith("error"), r.end_reason
    row = {k: v for k, v in r.as_row().items() if k not in WALL_CLOCK_COLUMNS}
    trace = Path(spec.trace_path or "")
    return row, trace.read_bytes(), trace.with_name(f"{trace.stem}.decisions.csv").read_bytes()


def test_episodes_on_a_kept_world_and_sensors_are_the_episodes_run_cold(tmp_path: Path) -> None:
    first = _spec("FTFT", "slow", 3, "sensors", tmp_path / "a.csv")
    other = _spec("TTFF", "fast", 8, "sensors", tmp_path / "b.csv")
    truth = _spec("FFTT", "fast", 5, "ground_truth", tmp_path / "c.csv")
    cold = {s.seed: _run(s, None) for s in (first, other, truth)}
    reuse = Reuse()
    try:
        assert _run(first, reuse) == cold[3]
        world, sensors = reuse._world, reuse._observer
        assert world is not None
        assert sensors is not None
        assert _run(other, reuse) == cold[8]
        assert _run(truth, reuse) == cold[5]
        assert _run(first, reuse) == cold[3]  # the first again, after two others on the same world and camera
        assert (reuse._world, reuse._observer) == (world, sensors)  # kept, not built again
    finally:
        reuse.close()


def test_ground_truth_on_a_world_without_visuals_then_sensors_on_one_with_them(tmp_path: Path) -> None:
    """A ground-truth episode builds its world without the paint only the sensors see; the next sensor episode
    gets a world with it, and a ground-truth episode after that keeps that one: each is the cold run."""
    truth = _spec("FFTT", "fast", 5, "ground_truth", tmp_path / "c.csv")
    first = _spec("FTFT", "slow", 3, "sensors", tmp_path / "a.csv")
    cold = {s.seed: _run(s, None) for s in (truth, first)}
    reuse = Reuse()
    try:
        assert _run(truth, reuse) == cold[5]
        assert reuse._world is not None
        assert not reuse._world.visuals
        assert _run(first, reuse) == cold[3]
        seen = reuse._world
        assert seen.visuals
        assert _run(truth, reuse) == cold[5]
        assert reuse._world is seen  # kept: its physics is the same bits
    finally:
        reuse.close()


def test_an_episode_that_failed_leaves_nothing_to_the_next(tmp_path: Path) -> None:
    spec = _spec("FTFT", "fast", 2, "sensors", tmp_path / "a.csv")
    cold = _run(spec, None)
    (tmp_path / "file").write_text("")
    broken = dataclasses.replace(spec, trace_path=tmp_path / "file" / "trace.csv")  # cannot be written
    reuse = Reuse()
    try:
        _run(spec, reuse)
        r = run_episode(broken, reuse=reuse)
        assert str(r.end_reason).startswith("error")
        assert reuse._world is None
        assert reuse._observer is None
        assert _run(spec, reuse) == cold
    finally:
        reuse.close()


def test_a_worker_takes_the_rulebooks_its_campaign_solved(monkeypatch: pytest.MonkeyPatch) -> None:
    """What the campaign's process solved reaches a worker over its connection (pickled) and is used there
    as solved: the worker does not solve the rules file again."""
    from ego_sim import episode
    from ego_sim.campaign import worker

    spec = EpisodeSpec(rules=DEFAULT_RULES)
    monkeypatch.setattr(episode, "_RULEBOOKS", {})
    solved = episode.rulebook_of(spec)
    sent = pickle.loads(pickle.dumps(worker.solved_rulebooks()))
    monkeypatch.setattr(episode, "_RULEBOOKS", {})  # the worker, a fresh process
    worker.adopt_rulebooks(sent)
    (book,) = sent.values()
    assert episode.rulebook_of(spec) is book
    ours, theirs = book.model(0).policy, solved.model(0).policy
    assert (ours.fluents, ours.actions) == (theirs.fluents, theirs.actions)
    assert np.array_equal(ours.q, theirs.q)
    assert np.array_equal(ours.choice, theirs.choice)


def test_a_ground_truth_video_between_sensor_episodes(tmp_path: Path) -> None:
    """A ground-truth episode filmed in a warm worker opens its own camera: the kept sensors' GL context
    is closed first (one context at a time), and the next sensor episode is still the cold one."""
    first = _spec("FTFT", "slow", 3, "sensors", tmp_path / "a.csv")
    filmed = dataclasses.replace(
        _spec("FFTT", "fast", 5, "ground_truth", tmp_path / "c.csv"), video_path=tmp_path / "c.mp4"
    )
    cold = _run(first, None), _run(filmed, None)
    reuse = Reuse()
    try:
        assert _run(first, reuse) == cold[0]
        assert _run(filmed, reuse) == cold[1]
        assert reuse._observer is None  # closed for the video's camera
        assert (tmp_path / "c.mp4").stat().st_size > 0
        assert _run(first, reuse) == cold[0]
    finally:
        reuse.close()


def test_a_sensor_episode_after_a_filmed_one_on_the_same_camera(tmp_path: Path) -> None:
    """A filmed sensor episode leaves its top-down view's GL context on the kept camera; the next
    episode's frames are still the cold run's."""
    filmed = dataclasses.replace(_spec("TTFF", "fast", 8, "sensors", tmp_path / "b.csv"), video_path=tmp_path / "b.mp4")
    first = _spec("FTFT", "slow", 3, "sensors", tmp_path / "a.csv")
    cold = _run(first, None)
    reuse = Reuse()
    try:
        _run(filmed, reuse)
        assert reuse._observer is not None
        assert _run(first, reuse) == cold
    finally:
        reuse.close()
