"""What one episode is asked to do (:class:`EpisodeSpec`) and what it reports (:class:`EpisodeResult`).

These two records are the whole contract between the episode runner
(``ego_sim.episode.run_episode``) and everything that drives many episodes
(``ego_sim.campaign``) or prints one (``ego_sim.cli``).
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

from ego_sim import paths
from ego_sim.errors import UserError

PerceptionMode = Literal["ground_truth", "sensors"]
ScenarioKind = Literal["paper", "density"]

BANDS: dict[str, tuple[float, float]] = {
    # The paper's speed bands for the other cars, uniform in [low, high] m/s.
    "slow": (3.5, 5.0),
    "fast": (5.0, 10.0),
}

_CONFIG_RE = re.compile(r"^[TF]{4}$")

ALL_CONFIGS: tuple[str, ...] = tuple("".join("T" if (i >> (3 - b)) & 1 else "F" for b in range(4)) for i in range(16))


def check_config(config: str, where: str = "--config") -> str:
    """Validate a paper scenario code (four letters T/F in the order N, NW, SW, W)."""
    if not _CONFIG_RE.match(config):
        raise UserError(
            f"unknown scenario {config!r}",
            where=where,
            hint="use four letters T (free) or F (occupied) in the order N, NW, SW, W, e.g. FTFT",
        )
    return config


def check_band(band: str, where: str = "--band") -> str:
    if band not in BANDS:
        raise UserError(f"unknown speed band {band!r}", where=where, hint=f"use one of: {', '.join(BANDS)}")
    return band


@dataclass(frozen=True, slots=True)
class EpisodeSpec:
    """One episode.

    Attributes:
        kind: ``"paper"`` (one of the 16 occupancy scenarios) or ``"density"``
            (SUMO flows on both lanes at ``density_veh_per_km_per_lane``).
        seed: the episode's seed; SUMO gets it as ``--seed`` and every random
            draw of the episode comes from streams derived from it.
        config: paper scenario code (N, NW, SW, W; T = free), for ``kind="paper"``.
        band: ``"slow"`` or ``"fast"``: the other cars' speed band.
        density_veh_per_km_per_lane: traffic density for ``kind="density"`` [veh/km/lane].
        duration_s: simulated time limit [s].
        rules: the MDP-ProbLog program the policy is solved from.
        perception: ``"ground_truth"`` or ``"sensors"``.
        step_length_s: SUMO step, also the co-simulation step [s].
        decision_hz: how often the policy is consulted [Hz].
        trace_path: write a per-step CSV trace here.
        sumo_output_dir: write SUMO's FCD and collision output and a replay .sumocfg here.
        video_path: write the camera + top-down video here (sensors mode).
        labels: free-form identity (campaign, episode id, repetition) copied into the result.
    """

    kind: ScenarioKind = "paper"
    seed: int = 0
    config: str | None = "FTTT"
    band: str = "slow"
    density_veh_per_km_per_lane: float | None = None
    duration_s: float = 20.0
    rules: Path = field(default_factory=lambda: paths.DEFAULT_RULES)
    perception: PerceptionMode = "sensors"
    step_length_s: float = 0.05
    decision_hz: float = 10.0
    trace_path: Path | None = None
    sumo_output_dir: Path | None = None
    video_path: Path | None = None
    labels: tuple[tuple[str, str], ...] = ()


@dataclass(slots=True)
class EpisodeResult:
    """What an episode reports. ``as_row`` flattens it for ``episodes.csv``.

    Attributes (units in the names):
        ideal_action: Table 1's action for the scenario, from the solved policy
            ("" for density episodes).
        chosen_action: the behavior the decision module committed to (see
            ``ego_sim.episode`` for the definition).
        correct: chosen_action == ideal_action.
        crash: None, or the ego's first crash type: "rear", "side", "other".
        end_reason: "duration", "crash", "off_road", "end_of_road", or "error: ...".
        occupancy_accuracy: sensors only: the share of the four regions perception got
            right at the policy's decisions, against ground truth; ``occupancy_accuracy_N``
            and its siblings: the same per region.
        end_lane, end_offset_m: the ego's true lane at the end and its offset from that
            lane's centre, left positive [m].
    """

    kind: str
    seed: int
    config: str
    band: str
    density_veh_per_km_per_lane: float
    perception: str
    ideal_action: str = ""
    chosen_action: str = ""
    correct: bool = False
    crash: str | None = None
    crash_time_s: float | None = None
    crash_other: str = ""
    end_reason: str = "duration"
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    distance_m: float = 0.0
    mean_speed_mps: float = 0.0
    steady_motion_time_s: float = 0.0
    keep_distance_time_s: float = 0.0
    overtaking_time_s: float = 0.0
    overtakes_started: int = 0
    overtakes_completed: int = 0
    overtakes_aborted: int = 0
    min_ttc_s: float | None = None
    sumo_collisions: int = 0
    decisions: int = 0
    occupancy_accuracy: float | None = None
    occupancy_accuracy_N: float | None = None
    occupancy_accuracy_NW: float | None = None
    occupancy_accuracy_SW: float | None = None
    occupancy_accuracy_W: float | None = None
    velocity_rmse_mps: float | None = None
    lane_offset_rms_m: float | None = None
    end_lane: int = 0
    end_offset_m: float = 0.0
    timeline: list[tuple[float, str]] = field(default_factory=list)
    labels: dict[str, str] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    def as_row(self) -> dict[str, object]:
        """A flat dict of scalars (labels first), for CSV and JSON."""
        row: dict[str, object] = dict(self.labels)
        data = asdict(self)
        for key in ("labels", "timeline", "timings_s"):
            data.pop(key)
        row.update(data)
        row["timeline"] = ";".join(f"{t:.2f}:{b}" for t, b in self.timeline)
        return row
