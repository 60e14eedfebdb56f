"""Per-episode SUMO outputs of a campaign: ``sumo_output = "failures" | "all" | "none"`` in a spec.

With ``"all"`` or ``"failures"`` every episode runs with ``--sumo-output DIR/sumo/<episode_id>/``
(SUMO's FCD and collision output and a ``replay.sumocfg``, see ``ego_sim.traffic.replay``); with
``"failures"`` the folder of an episode that ran without failing or crashing is deleted as its
row arrives, so the folder keeps what is worth replaying. SUMO writes as the episode runs: it
cannot know in advance which episode will fail.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from ego_sim.campaign.executors import Executor
from ego_sim.campaign.worker import Row
from ego_sim.spec import EpisodeSpec

SUMO_DIR = "sumo"
"""The campaign folder's subfolder of per-episode SUMO outputs: ``sumo/<episode_id>/``."""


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
