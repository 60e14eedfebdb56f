"""The report's table of episodes: one row per episode, its video if the campaign recorded one
(``videos/<episode_id>.mp4`` in the campaign folder, linked by relative path) and the command
that plays it again.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from pathlib import Path
from urllib.parse import quote

from ego_sim.campaign.store import VIDEOS_DIR
from ego_sim.report.cells import esc, short
from ego_sim.report.tables import Row, action_title
from ego_sim.spec import replay_command

EPISODE_COLUMNS: tuple[str, ...] = (
    "episode_id",
    "config",
    "density_veh_per_km_per_lane",
    "band",
    "repetition",
    "seed",
    "status",
    "ideal_action",
    "chosen_action",
    "correct",
    "crash",
    "crash_time_s",
    "end_reason",
    "sim_time_s",
    "wall_time_s",
    "distance_m",
    "mean_speed_mps",
    "overtakes_started",
    "min_ttc_s",
    "occupancy_accuracy",
    "velocity_rmse_mps",
    "lane_offset_rms_m",
    "error",
)


def videos_in(folder: Path) -> set[str]:
    """The episode ids that have a video in ``folder/videos``."""
    return {p.stem for p in (folder / VIDEOS_DIR).glob("*.mp4")}


def table(rows: Sequence[Row], videos: Collection[str] = ()) -> str:
    kinds = {r.get("kind") for r in rows}
    only_paper = {"config", "ideal_action", "chosen_action", "correct"}
    present = [
        c
        for c in EPISODE_COLUMNS
        if any(r.get(c) for r in rows)
        and (c not in only_paper or "paper" in kinds)
        and (c != "density_veh_per_km_per_lane" or "density" in kinds)
    ] or ["episode_id"]
    with_video = any(r.get("episode_id", "") in videos for r in rows)
    head = (
        "".join(
            f"<th class=l>{esc(c)}</th>" if c in ("episode_id", "error", "end_reason") else f"<th>{esc(c)}</th>"
            for c in present
        )
        + ("<th class=l>video</th>" if with_video else "")
        + "<th class=l>replay</th>"
    )
    body = []
    for r in rows:
        cells = []
        for c in present:
            v = r.get(c, "")
            cls = "l" if c in ("episode_id", "end_reason") else ("err l" if c == "error" else "")
            if c == "status" and v != "ok":
                cls = "bad"
            if c == "correct":
                cls = "good" if v == "True" else "bad"
            if c in ("ideal_action", "chosen_action"):
                v = action_title(v) if v else ""
            cells.append(f'<td class="{cls}">{esc(short(v))}</td>')
        if with_video:
            episode = r.get("episode_id", "")
            src = f"{VIDEOS_DIR}/{quote(episode)}.mp4"
            cells.append(
                f'<td class=l><details><summary>play</summary><video controls preload="none" src="{esc(src)}">'
                f"</video></details></td>"
                if episode in videos
                else "<td></td>"
            )
        cells.append(
            f"<td class=l><details><summary>command</summary><code>{esc(replay_command(r))}</code></details></td>"
        )
        body.append(f"<tr>{''.join(cells)}</tr>")
    return (
        "<h2>Episodes</h2>"
        '<p class="muted">Each episode plays again from its row\'s command (replay); '
        "add --trace, --video or --sumo-output to see it.</p>"
        '<input type="search" placeholder="filter rows…" data-filter="episodes" aria-label="filter episodes">'
        f'<div class="scroll"><table id="episodes" class="sortable"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )
