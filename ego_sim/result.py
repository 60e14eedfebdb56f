"""What one episode reports: :class:`EpisodeResult`, one row of ``episodes.csv``."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from ego_sim.spec import EpisodeSpec, cell_of, parameter_columns
from ego_sim.types import CrashKind


@dataclass(slots=True)
class EpisodeResult:
    """What an episode reports. ``as_row`` flattens it for ``episodes.csv``.

    Attributes (units in the names):
        kind, seed, config, band, density_veh_per_km_per_lane, perception: the spec's identity
            (config "" for density episodes, density None for paper ones: an empty cell, band by name).
        parameters: the spec's other parameters (:func:`parameter_columns`).
        ideal_action: Table 1's action for the scenario, from the solved policy
            ("" for density episodes).
        chosen_action: the behavior the decision module committed to (see
            ``ego_sim.episode`` for the definition).
        correct: chosen_action == ideal_action: the car *executes its policy* (fidelity, not quality).
            For a library scenario the ideal action is the policy's action on the true state at the first decision.
        decisions: how often the policy was consulted; decisions_agreeing: at how many of them
            its action on the perceived state was its action on the true state (the ego
            executes its policy).
        free_N_tp, free_N_fp, free_N_fn, free_N_tn (and for NW, SW, W): at the decisions, the
            region's fluent perceived against true, "free" the positive: fp = perceived free
            while occupied (the dangerous error), fn = perceived occupied while free.
        disagreements_N (and NW, SW, W): the disagreeing decisions at which that region was
            perceived wrong (its share of the causes; one decision can have several).
        event_time_s: a library scenario's event (cut-in, braking, ...): when it began [s], None if never.
        reference_action, reference_decisions, reference_agreeing: with ``reference``: its action on the
            true state at the first decision, and at how many decisions the action taken was the reference's.
        crash: None, or how the ego's first crash happened (:data:`~ego_sim.types.CrashKind`).
        end_reason: "duration", "manoeuvre_done" (``until``), "crash", "off_road", "end_of_road",
            "sumo: ...", or "error: ...".
        occupancy_accuracy: sensors only: the share of the four regions perception got
            right at the policy's decisions, against ground truth; ``occupancy_accuracy_N``
            and its siblings: the same per region.
        end_lane, end_offset_m: the ego's true lane at the end and its offset from that
            lane's centre, left positive [m].
        min_ttc_s, max_drac_mps2, min_pet_s, conflicts: SUMO's surrogate safety measures
            from its SSM device on the ego twin (``ego_sim.traffic.ssm``; one lane at a time):
            the smallest time to collision [s], the largest deceleration rate to avoid a
            crash [m/s^2] and the smallest post-encroachment time [s] over the ego's SSM
            conflicts (None: no conflict had one; SUMO's thresholds TTC < 3 s, DRAC > 3 m/s^2,
            PET < 2 s make an encounter a conflict), and the number of conflicts.
        min_ttc_footprint_s: ours (``ego_sim.safety.footprint_ttc``): the smallest time to
            collision of the ego's footprint against every car whose path overlaps it (both
            lanes during a lane change), every step, no threshold [s] (None: nobody closed in).
        max_decel_mps2, hard_brakes, max_jerk_mps3: from the ego's MuJoCo speed every step
            (``ego_sim.safety.MotionMeter``): its largest deceleration [m/s^2], the number of
            hard-braking events (beyond 4 m/s^2) and its largest absolute jerk [m/s^3].
        state_accuracy: sensors only: the share of the deciding model's fluents perception got
            right at the policy's decisions, against ground truth (None for a paper or density episode).
        placed_state: the state the scenario placed, ``fluent=T/F`` in the deciding rules
            file's fluent order (in_lane fluents included); "" for density episodes.
    """

    kind: str
    seed: int
    config: str
    band: str
    density_veh_per_km_per_lane: float | None
    perception: str
    parameters: dict[str, object] = field(default_factory=dict)
    ideal_action: str = ""
    chosen_action: str = ""
    correct: bool = False
    crash: CrashKind | None = None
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
    max_drac_mps2: float | None = None
    min_pet_s: float | None = None
    conflicts: int = 0
    min_ttc_footprint_s: float | None = None
    max_decel_mps2: float = 0.0
    hard_brakes: int = 0
    max_jerk_mps3: float = 0.0
    event_time_s: float | None = None
    reference_action: str = ""
    reference_decisions: int = 0
    reference_agreeing: int = 0
    sumo_collisions: int = 0
    decisions: int = 0
    decisions_agreeing: int = 0
    free_N_tp: int = 0
    free_N_fp: int = 0
    free_N_fn: int = 0
    free_N_tn: int = 0
    free_NW_tp: int = 0
    free_NW_fp: int = 0
    free_NW_fn: int = 0
    free_NW_tn: int = 0
    free_SW_tp: int = 0
    free_SW_fp: int = 0
    free_SW_fn: int = 0
    free_SW_tn: int = 0
    free_W_tp: int = 0
    free_W_fp: int = 0
    free_W_fn: int = 0
    free_W_tn: int = 0
    disagreements_N: int = 0
    disagreements_NW: int = 0
    disagreements_SW: int = 0
    disagreements_W: int = 0
    occupancy_accuracy: float | None = None
    occupancy_accuracy_N: float | None = None
    occupancy_accuracy_NW: float | None = None
    occupancy_accuracy_SW: float | None = None
    occupancy_accuracy_W: float | None = None
    velocity_rmse_mps: float | None = None
    state_accuracy: float | None = None
    lane_offset_rms_m: float | None = None
    end_lane: int = 0
    placed_state: str = ""
    end_offset_m: float = 0.0
    timeline: list[tuple[float, str]] = field(default_factory=list)
    labels: dict[str, str] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, spec: EpisodeSpec, **figures: Any) -> EpisodeResult:
        """The result of episode ``spec`` before it ran (``figures``: fields to set now)."""
        return cls(
            kind=spec.kind,
            seed=spec.seed,
            config=cell_of(spec),
            band=spec.band.name,
            density_veh_per_km_per_lane=(
                None if spec.kind in ("paper", "state") else float(spec.density_veh_per_km_per_lane or 0.0)
            ),
            perception=spec.perception,
            parameters=parameter_columns(spec),
            labels=dict(spec.labels),
            **figures,
        )

    def as_row(self) -> dict[str, object]:
        """A flat dict of scalars (labels first, then the spec, then the figures), for CSV and JSON."""
        row: dict[str, object] = dict(self.labels)
        for f in fields(self):
            if f.name == "parameters":
                row.update(self.parameters)
            elif f.name not in ("labels", "timeline", "timings_s"):
                row[f.name] = getattr(self, f.name)
        row["timeline"] = ";".join(f"{t:.2f}:{b}" for t, b in self.timeline)
        return row
