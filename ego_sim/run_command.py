"""``ego-sim run``: play one scenario (a paper configuration, or a model's state) and print its summary."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

from ego_sim.errors import UserError
from ego_sim.policy import sandbox
from ego_sim.result import EpisodeResult
from ego_sim.spec import BANDS, EpisodeSpec, ScenarioKind, choices, input_type, param, replay_command, spec_fields
from ego_sim.types import CONFIG_REGIONS
from ego_sim.validate import check_spec

log = logging.getLogger(__name__)

EXIT_EPISODE_FAILED = 1
"""Exit status of a run whose episode ended with an error (the summary is printed; a user error is 2)."""


class _Append(argparse.Action):
    """Collect a repeated flag's values in a tuple (the field's type)."""

    def __call__(
        self, parser: argparse.ArgumentParser, ns: argparse.Namespace, values: Any, option: Any = None
    ) -> None:
        setattr(ns, self.dest, (*getattr(ns, self.dest, ()), values))


def _scenario_params() -> str:
    """Every library scenario's parameters and default ranges, for ``--help``."""
    from ego_sim import scenarios

    return "; ".join(
        f"{name}: " + ", ".join(f"{q.name} [{q.low:g}, {q.high:g}] {q.unit}" for q in scenarios.get(name).params)
        for name in scenarios.names()
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per :class:`EpisodeSpec` field that has one, with the field's help, default and choices."""
    defaults = EpisodeSpec()
    for name, f in spec_fields().items():
        p = param(f)
        if p.flag is None:
            continue
        default = getattr(defaults, name)
        options: dict[str, Any] = {"dest": name, "type": input_type(name), "help": p.help}
        allowed = tuple(BANDS) if name == "band" else choices(name)
        if allowed:  # shown, and checked by check_spec like every other value
            options["metavar"] = "{" + ",".join(allowed) + "}"
        elif input_type(name) is Path or name == "rules":  # rules: FILE, or LANE=FILE pairs
            options["metavar"] = "DIR" if p.output == "dir" else "FILE"
        if name == "config":
            options["help"] = (
                f"{p.help}; one of the codes below (a paper scene unless --scenario, --state or --density)"
            )
        elif name == "state":
            options["help"] = f"{p.help} (instead of --config)"
        elif name == "params":
            options.update(action=_Append, default=(), metavar="K=V", help=f"{p.help}. {_scenario_params()}")
        elif default is not None:
            options["default"] = default.name if name == "band" else default
        parser.add_argument(p.flag, **options)
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object instead of the summary")
    sandbox.add_arguments(parser)


def spec_from_args(args: argparse.Namespace) -> EpisodeSpec:
    """The episode the flags describe: a scenario (``--config``), a state (``--state``), or a density
    episode (``--density``)."""
    values = {name: getattr(args, name) for name, f in spec_fields().items() if param(f).flag is not None}
    density = values.get("density_veh_per_km_per_lane") is not None
    state = values.get("state") is not None
    if density and (values.get("config") is not None or values.get("scenario") or state):
        raise UserError("a run plays a scene or a traffic density, not both", where="--density")
    if state and values.get("config") is not None:
        raise UserError("give either --config or --state, not both", where="--state")
    kind: ScenarioKind = (
        "density" if density else "scenarios" if values.get("scenario") else "state" if state else "paper"
    )
    if kind == "paper" and values.get("config") is None:
        raise UserError(
            "give a paper scene (--config FTFT), a state (--state free_N=F,...) or a library scenario "
            "(--scenario NAME)",
            where="run",
            hint="or a traffic density (--density 30)",
        )
    # The one validator of every episode, naming the flags: the same checks as a campaign spec's.
    return check_spec(EpisodeSpec(kind=kind, **values))


def main(args: argparse.Namespace) -> int:
    from ego_sim.episode import run_episode

    spec = spec_from_args(args)
    log.info("running %s", replay_command(spec))
    result = run_episode(spec, limits=sandbox.from_args(args))
    print(json.dumps(summary_json(result)) if args.json else summary_text(result))
    if result.end_reason.startswith("error"):
        print(f"ego-sim run: the episode ended with an {result.end_reason}", file=sys.stderr)
        return EXIT_EPISODE_FAILED
    return 0


JSON_ONLY: dict[str, str] = {
    "timeline": "a list of [time_s, behavior] pairs (episodes.csv: the same pairs as text)",
}
"""``--json`` keys whose value is shaped differently from the ``episodes.csv`` column of that name."""


def summary_json(r: EpisodeResult) -> dict[str, object]:
    """The documented JSON shape of ``ego-sim run --json`` (docs/outputs.md): the ``episodes.csv`` names."""
    return {
        "kind": r.kind,
        "config": r.config,
        "scenario": r.parameters.get("scenario"),
        "policy": r.parameters.get("policy"),
        "event_time_s": r.event_time_s,
        "lane": r.parameters.get("lane", 0),
        "lanes": r.parameters.get("lanes", 2),
        "state": {k: v == "T" for k, _, v in (p.partition("=") for p in r.placed_state.split(",") if p)},
        "band": r.band,
        "density_veh_per_km_per_lane": r.density_veh_per_km_per_lane,
        "seed": r.seed,
        "perception": r.perception,
        "ideal_action": r.ideal_action,
        "chosen_action": r.chosen_action,
        "correct": r.correct,
        "crash": r.crash,
        "crash_time_s": r.crash_time_s,
        "crash_other": r.crash_other or None,
        "end_reason": r.end_reason,
        "sim_time_s": r.sim_time_s,
        "wall_time_s": round(r.wall_time_s, 3),
        "distance_m": round(r.distance_m, 3),
        "overtakes_started": r.overtakes_started,
        "overtakes_completed": r.overtakes_completed,
        "occupancy_accuracy": r.occupancy_accuracy,
        **{f"occupancy_accuracy_{k}": getattr(r, f"occupancy_accuracy_{k}") for k in CONFIG_REGIONS},
        "state_accuracy": r.state_accuracy,
        "velocity_rmse_mps": r.velocity_rmse_mps,
        "lane_offset_rms_m": r.lane_offset_rms_m,
        "decisions": r.decisions,
        "decisions_agreeing": r.decisions_agreeing,
        **{f"free_{k}_{c}": getattr(r, f"free_{k}_{c}") for k in CONFIG_REGIONS for c in ("tp", "fp", "fn", "tn")},
        **{f"disagreements_{k}": getattr(r, f"disagreements_{k}") for k in CONFIG_REGIONS},
        "min_ttc_s": r.min_ttc_s,
        "max_drac_mps2": r.max_drac_mps2,
        "min_pet_s": r.min_pet_s,
        "conflicts": r.conflicts,
        "min_ttc_footprint_s": r.min_ttc_footprint_s,
        "max_decel_mps2": r.max_decel_mps2,
        "hard_brakes": r.hard_brakes,
        "max_jerk_mps3": r.max_jerk_mps3,
        "timeline": [[t, b] for t, b in r.timeline],
    }


def _show(x: float | None, unit: str) -> str:
    return "-" if x is None else f"{x:.2f} {unit}"


def summary_text(r: EpisodeResult) -> str:
    crash = "none" if r.crash is None else f"{r.crash} at {r.crash_time_s:.2f} s with {r.crash_other}"
    rtf = r.sim_time_s / r.wall_time_s if r.wall_time_s > 0 else math.inf
    what = (
        f"density {r.density_veh_per_km_per_lane:g} veh/km/lane"
        if r.kind == "density"
        else r.config or r.parameters.get("scenario")
    )
    verdict = f"  [{'executes its policy' if r.correct else 'does NOT execute its policy'}]" if r.ideal_action else ""
    lines = [
        f"scenario       {what} ({r.band} band, seed {r.seed}, {r.perception})",
        *(
            [f"state          {r.placed_state} (lane {r.parameters.get('lane')} of {r.parameters.get('lanes')})"]
            if r.kind == "state"
            else []
        ),
        f"ideal action   {r.ideal_action or '(none: not a paper scene)'}",
        f"chosen action  {r.chosen_action or '(no decision)'}{verdict}",
        f"crash          {crash}",
        f"ended by       {r.end_reason}",
        f"distance       {r.distance_m:.1f} m",
        f"decisions      {r.decisions}, {r.decisions_agreeing} with the true state's action",
        f"safety         min TTC {_show(r.min_ttc_s, 's')} (SUMO SSM; footprint {_show(r.min_ttc_footprint_s, 's')}), "
        f"max DRAC {_show(r.max_drac_mps2, 'm/s^2')}, {r.conflicts} SSM conflicts, "
        f"max decel {r.max_decel_mps2:.2f} m/s^2, {r.hard_brakes} hard brakes",
        "behaviors      " + " -> ".join(f"{b}@{t:.1f}s" for t, b in r.timeline),
        f"time           {r.sim_time_s:.2f} s simulated in {r.wall_time_s:.2f} s wall ({rtf:.0f}x real time)",
    ]
    return "\n".join(lines)
