"""Per-episode outputs of a campaign: ``sumo_output`` and ``video`` = ``"failures" | "all" | "none"`` in a spec.

SUMO outputs:

With ``"all"`` or ``"failures"`` every episode runs with ``--sumo-output DIR/sumo/<episode_id>/``
(SUMO's FCD and collision output and a ``replay.sumocfg``, see ``ego_sim.traffic.replay``); with
``"failures"`` the folder of an episode that ran without failing or crashing is deleted as its
row arrives, so the folder keeps what is worth replaying. SUMO writes as the episode runs: it
cannot know in advance which episode will fail.

Videos (``videos/<episode_id>.mp4``, the camera beside a top-down view, ``ego_sim.video``): with
``"all"`` every episode records its own; with ``"failures"`` (the default) the episodes that failed
or crashed are played once more after the campaign, with the video on. An episode is one seed's
result bit for bit, and filming it reads what the episode renders anyway (a ground-truth episode
renders a noise-free camera of its own), so the second play is the first one, filmed; its row is
checked against the stored one. Encoding costs about 25 ms a frame (10 frames per simulated
second), which a campaign pays only for the episodes worth watching.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from ego_sim.campaign.csvfile import text_row
from ego_sim.campaign.executors import TIMED_OUT, Executor
from ego_sim.campaign.store import VIDEOS_DIR
from ego_sim.campaign.worker import Row
from ego_sim.spec import EpisodeSpec

SUMO_DIR = "sumo"
"""The campaign folder's subfolder of per-episode SUMO outputs: ``sumo/<episode_id>/``."""

# Columns of a row that a second play of the episode must reproduce (not the machine's timings, not the
# labels a campaign adds).
_REPLAYED = ("seed", "status", "chosen_action", "crash", "crash_time_s", "end_reason", "sim_time_s", "distance_m")

log = logging.getLogger(__name__)


def worth_keeping(row: Row) -> bool:
    """A failed or crashed episode: the ones ``"failures"`` keeps."""
    return row.get("status") != "ok" or bool(row.get("crash"))


def with_sumo_output(episodes: Sequence[EpisodeSpec], root: Path) -> list[EpisodeSpec]:
    """Each episode writing its SUMO outputs to ``root/<episode_id>/``."""
    return [replace(e, sumo_output_dir=root / dict(e.labels)["episode_id"]) for e in episodes]


@dataclass(slots=True)
class KeepFailures:
    """An executor that deletes the SUMO outputs of the episodes that neither failed nor crashed."""

    inner: Executor

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def workers(self) -> int:
        return self.inner.workers

    def run(self, episodes: Sequence[EpisodeSpec]) -> Iterator[tuple[int, Row]]:
        for index, row in self.inner.run(episodes):
            folder = episodes[index].sumo_output_dir
            if folder is not None and not worth_keeping(row):
                shutil.rmtree(folder, ignore_errors=True)
            yield index, row


def sumo_outputs(
    episodes: Sequence[EpisodeSpec], executor: Executor, choice: str, out_dir: Path
) -> tuple[Sequence[EpisodeSpec], Executor]:
    """The episodes and executor of a campaign whose spec says ``sumo_output = choice``."""
    if choice == "none":
        return episodes, executor
    episodes = with_sumo_output(episodes, out_dir / SUMO_DIR)
    return episodes, (KeepFailures(executor) if choice == "failures" else executor)


def _episode_id(episode: EpisodeSpec) -> str:
    return dict(episode.labels)["episode_id"]


def with_video(episodes: Sequence[EpisodeSpec], root: Path) -> list[EpisodeSpec]:
    """Each episode writing its video to ``root/<episode_id>.mp4``."""
    return [replace(e, video_path=root / f"{_episode_id(e)}.mp4") for e in episodes]


def videos_up_front(episodes: Sequence[EpisodeSpec], choice: str, out_dir: Path) -> Sequence[EpisodeSpec]:
    """The episodes of a campaign whose spec says ``video = choice``: ``"all"`` films them as they run."""
    return with_video(episodes, out_dir / VIDEOS_DIR) if choice == "all" else episodes


def film_failures(
    episodes: Sequence[EpisodeSpec], rows: Mapping[str, Mapping[str, str]], executor: Executor, out_dir: Path
) -> list[Path]:
    """Play again, filmed, every episode whose row in ``rows`` (episode id -> row) failed or crashed and
    that has no video yet, except those that ran past their timeout (filmed, they would only run past it
    again, and a killed encoder leaves no playable file); returns the videos written. A second play that
    does not reproduce its row is logged as a warning (its video is kept: it shows what happened the
    second time)."""
    root = out_dir / VIDEOS_DIR
    todo = [
        e
        for e in episodes
        if _episode_id(e) in rows and worth_keeping(dict(rows[_episode_id(e)]))
        and not str(rows[_episode_id(e)].get("error") or "").startswith(TIMED_OUT)
        and not (root / f"{_episode_id(e)}.mp4").exists()
    ]  # fmt: skip
    if not todo:
        return []
    filmed = with_video([replace(e, sumo_output_dir=None) for e in todo], root)
    written = []
    for index, row in executor.run(filmed):
        episode_id = _episode_id(filmed[index])
        stored = rows[episode_id]
        replayed = text_row(row)
        differs = [k for k in _REPLAYED if replayed.get(k, "") != str(stored.get(k, ""))]
        if differs:
            log.warning("%s played again for its video gave other %s", episode_id, ", ".join(differs))
        video = filmed[index].video_path
        if video is not None and video.exists():
            written.append(video)
    return written
