"""What one episode is asked to do (:class:`EpisodeSpec`) and what it reports (:class:`EpisodeResult`).

These two records are the whole contract between the episode runner
(``ego_sim.episode.run_episode``) and everything that drives many episodes
(``ego_sim.campaign``) or prints one (``ego_sim.cli``).

:class:`EpisodeSpec` is also the schema of an episode's parameters: each field
carries a :class:`Param` (what it means, its range, its ``ego-sim run`` flag,
whether a campaign may set and sweep it). The campaign spec reader, the
``run`` command's flags, the one validator :func:`check_spec`, the campaign
record and the columns of ``episodes.csv`` all read it from there, so a new
episode parameter is one new field.
"""

from __future__ import annotations

import functools
import math
import re
import shlex
from collections.abc import Callable, Mapping, Sequence
from dataclasses import Field, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from ego_sim import paths
from ego_sim.clock import TIME_TOLERANCE_S
from ego_sim.errors import UserError
from ego_sim.policy import DEFAULT_GAMMA
from ego_sim.types import CONFIG_REGIONS, Band, CameraSpec, CrashKind, LidarSpec
from ego_sim.vtypes import VTYPE_FILE

PerceptionMode = Literal["sensors", "ground_truth"]
EpisodeEnd = Literal["duration", "manoeuvre_done"]
ScenarioKind = Literal["paper", "density", "scenarios", "state"]
Placement = Literal["centre", "uniform"]
Guards = Literal["on", "off"]

BUILTIN_POLICIES: dict[str, str] = {
    "always_keep_distance": "keep distance in every state",
    "always_steady": "steady motion in every state",
    "sumo": "SUMO's own car-following (Krauss) and lane-change (LC2013) models drive; the MuJoCo car follows",
}
"""Comparison policies selectable wherever a rules file is (``--policy NAME``)."""

LaneRules = tuple[tuple[int, Path], ...]
"""Rules files per lane: ``((0, right.pl), (1, left.pl))`` (``--rules 0=right.pl,1=left.pl``)."""

State = tuple[tuple[str, bool], ...]
"""A model's state: (fluent, value) pairs (``--state free_N=F,free_W=T``)."""

BANDS: dict[str, Band] = {
    # The paper's speed bands for the other cars (Sect. 5). The ego's cruise speed is faster than
    # every car of its band, so a car ahead is always caught up with and overtaking has something to pass.
    "slow": Band("slow", (3.5, 5.0), ego_cruise_mps=8.0),
    "fast": Band("fast", (5.0, 10.0), ego_cruise_mps=13.0),
}

NET_FILE = "road.net.xml"


def default_net() -> Path:
    """The project's road, ``sumo_net/road.net.xml``; ``ego_sim.traffic.ensure_net`` rebuilds it from its
    sources when it is stale or missing (in the user's cache for an installed package)."""
    return paths.SUMO_NET_DIR / NET_FILE


def road_net(spec: EpisodeSpec) -> Path:
    """The net an episode drives on: ``spec.net``, or for the project's road the one with ``spec.lanes`` lanes."""
    from ego_sim.traffic.net import net_path

    if Path(spec.net).resolve() == default_net().resolve():
        return net_path(Path(spec.net).parent, lanes=spec.lanes)
    return Path(spec.net)


SUMO_MIN_STEP_S = 0.001
"""SUMO counts time in milliseconds: a shorter step length is zero to it [s]."""

_CONFIG_RE = re.compile(f"[TF]{{{len(CONFIG_REGIONS)}}}")

ALL_CONFIGS: tuple[str, ...] = tuple(
    "".join("T" if (i >> (len(CONFIG_REGIONS) - 1 - b)) & 1 else "F" for b in range(len(CONFIG_REGIONS)))
    for i in range(2 ** len(CONFIG_REGIONS))
)

_CAMERA, _LIDAR = CameraSpec(), LidarSpec()


# ----------------------------------------------------------------------------- the schema


@dataclass(frozen=True, slots=True)
class Param:
    """What the schema knows about one :class:`EpisodeSpec` field.

    Attributes:
        help: one line for ``--help`` and the docs.
        flag: the ``ego-sim run`` flag, or None when ``run`` does not set it.
        campaign: a campaign spec may set it (a list of values sweeps it, see ``sweep``).
        sweep: a campaign may give a list of values.
        at_least, above, below, at_most: the range of a number (inclusive, exclusive, exclusive, inclusive).
        file: for a path that must exist: what the file is called in messages ("rules file").
        output: for a path the episode writes: ``"file"`` or ``"dir"``.
        per_step: for a rate [Hz]: what happens at it ("decision"); it must not exceed one per step.
    """

    help: str
    flag: str | None = None
    campaign: bool = True
    sweep: bool = True
    at_least: float | None = None
    above: float | None = None
    below: float | None = None
    at_most: float | None = None
    file: str | None = None
    output: Literal["file", "dir"] | None = None
    per_step: str | None = None


def _p(help: str, **kw: Any) -> dict[str, Param]:
    """A field's metadata: its :class:`Param`."""
    return {"param": Param(help, **kw)}


@dataclass(frozen=True, slots=True)
class EpisodeSpec:
    """One episode. Each field's :class:`Param` (its metadata) says what it is; units are in the names.

    ``band`` may be given as a built-in band's name (``"fast"``); it is replaced by its :class:`Band`.
    ``labels`` is free-form identity (campaign, episode id, repetition) copied into the result.
    """

    kind: ScenarioKind = field(
        default="paper",
        metadata=_p(
            "paper: one of the 16 scenarios; density: SUMO flows on every lane; scenarios: the scenario library; "
            "state: cars placed from a state",
            sweep=False,
        ),
    )
    seed: int = field(
        default=0,
        metadata=_p(
            "episode seed (SUMO --seed and every random draw)", flag="--seed", campaign=False, at_least=0, below=2**31
        ),
    )
    config: str | None = field(
        default="FTTT", metadata=_p("scenario: four letters T/F for N, NW, SW, W (e.g. FTFT)", flag="--config")
    )
    scenario: str | None = field(
        default=None,
        metadata=_p(
            "a scenario of the library (ego_sim.scenarios): cut_in, cut_out, braking_leader, ...", flag="--scenario"
        ),
    )
    params: tuple[tuple[str, float, float], ...] = field(
        default=(),
        metadata=_p(
            "scenario parameters: k=v or k=low:high (drawn uniformly per seed); scenario.k for one scenario only",
            flag="--param",
            sweep=False,
        ),
    )
    placement: Placement = field(
        default="centre",
        metadata=_p(
            "paper scenes: cars at their regions' centres at the first decision (+-2 m), or uniform over the "
            "whole region and the band's speeds",
            flag="--placement",
        ),
    )
    state: State | None = field(
        default=None,
        metadata=_p(
            "scenario from a state: fluent=T/F for every region fluent of the lane's model (kind state)",
            flag="--state",
        ),
    )
    lanes: int = field(default=2, metadata=_p("lanes of the road, 2 or 3 (chooses the net)", flag="--lanes"))
    lane: int = field(default=0, metadata=_p("the ego's starting lane, 0 = the rightmost", flag="--lane", at_least=0))
    band: Band = field(
        default=BANDS["slow"],
        metadata=_p(
            "the other cars' speed band: " + ", ".join(f"{b} {list(BANDS[b].speed_mps)} m/s" for b in BANDS),
            flag="--band",
        ),
    )
    density_veh_per_km_per_lane: float | None = field(
        default=None,
        metadata=_p(
            "traffic density [veh/km/lane]: a density episode (SUMO flows on both lanes) instead of a scenario",
            flag="--density",
            above=0,
        ),
    )
    duration_s: float = field(default=20.0, metadata=_p("simulated time limit [s]", flag="--duration", above=0))
    until: EpisodeEnd = field(
        default="duration",
        metadata=_p(
            "duration: run duration_s; manoeuvre_done: end once the committed manoeuvre is done and the ego has "
            "driven steadily in its lane for a few seconds (duration_s the cap)",
            flag="--until",
        ),
    )
    lane_change_duration_s: float = field(
        default=0.0,
        metadata=_p(
            "how long a SUMO car's lane change takes [s]; 0: within one step (SUMO's default), > 0: it moves "
            "across (SUMO's --lanechange.duration), for scenarios whose cars cut in",
            flag="--lane-change-duration",
            at_least=0,
        ),
    )
    rules: Path | LaneRules = field(
        default_factory=lambda: paths.DEFAULT_RULES,
        metadata=_p(
            "MDP-ProbLog program the policy is solved from, or LANE=FILE pairs (one per lane)",
            flag="--rules",
            file="rules file",
        ),
    )
    vocabulary: Path | None = field(
        default=None,
        metadata=_p(
            "what the rules file's fluents and actions mean (default: X.toml beside X.pl, else the paper's)",
            flag="--vocabulary",
            file="vocabulary file",
        ),
    )
    policy: str | None = field(
        default=None,
        metadata=_p(
            "a built-in comparison policy (" + ", ".join(BUILTIN_POLICIES) + ") or a rules file, instead of --rules",
            flag="--policy",
            file="rules file",
        ),
    )
    reference: Path | None = field(
        default=None,
        metadata=_p(
            "score every decision against this rules file's action on the true state",
            flag="--reference",
            file="rules file",
        ),
    )
    guards: Guards = field(
        default="on",
        metadata=_p(
            "off: the behavior FSM carries out the policy's action without its own safety checks (no waiting for "
            "a free beside region, no closing-car check, no abort)",
            flag="--guards",
        ),
    )
    gamma: float = field(
        default=DEFAULT_GAMMA, metadata=_p("discount factor of value iteration", flag="--gamma", at_least=0, below=1)
    )
    net: Path = field(
        default_factory=default_net,
        metadata=_p(f"SUMO net of the road ({VTYPE_FILE} beside it)", flag="--net", file="net file"),
    )
    road_length_m: float | None = field(
        default=None,
        metadata=_p(
            "a straight road of this length [m], built with netconvert from the net's sources, instead of --net",
            flag="--road-length",
            at_least=500.0,
        ),
    )
    perception: PerceptionMode = field(
        default="sensors",
        metadata=_p("where the ego's knowledge comes from: its camera and lidar, or ground truth", flag="--perception"),
    )
    step_length_s: float = field(
        default=0.05, metadata=_p("SUMO and co-simulation step [s]", flag="--step-length", at_least=SUMO_MIN_STEP_S)
    )
    decision_hz: float = field(
        default=10.0,
        metadata=_p("how often the policy is consulted [Hz]", flag="--decision-hz", above=0, per_step="decision"),
    )
    camera_hz: float = field(
        default=_CAMERA.rate_hz,
        metadata=_p("camera frame rate [Hz]", flag="--camera-hz", above=0, per_step="camera frame"),
    )
    camera_noise_std_frac: float = field(
        default=_CAMERA.noise_std_frac,
        metadata=_p("camera pixel noise std, a fraction of 255", flag="--camera-noise", at_least=0, at_most=1),
    )
    lidar_hz: float = field(
        default=_LIDAR.rate_hz, metadata=_p("lidar scan rate [Hz]", flag="--lidar-hz", above=0, per_step="lidar scan")
    )
    lidar_noise_std_m: float = field(
        default=_LIDAR.noise_std_m, metadata=_p("lidar range noise std [m]", flag="--lidar-noise", at_least=0)
    )
    trace_path: Path | None = field(
        default=None, metadata=_p("write one CSV row per step here", flag="--trace", campaign=False, output="file")
    )
    sumo_output_dir: Path | None = field(
        default=None,
        metadata=_p(
            "write SUMO's FCD and collision output and a replay .sumocfg here",
            flag="--sumo-output",
            campaign=False,
            output="dir",
        ),
    )
    video_path: Path | None = field(
        default=None,
        metadata=_p(
            "write the camera beside a top-down view to this .mp4", flag="--video", campaign=False, output="file"
        ),
    )
    labels: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.band, str):  # a built-in band by name, as the CLI and a campaign spec write it
            object.__setattr__(self, "band", check_band(self.band, where="band"))


def param(f: Field[Any]) -> Param:
    """The :class:`Param` of an :class:`EpisodeSpec` field."""
    return f.metadata["param"]


@functools.cache
def spec_fields() -> dict[str, Field[Any]]:
    """The schema's fields (every :class:`EpisodeSpec` field but ``labels``), in declaration order."""
    return {f.name: f for f in fields(EpisodeSpec) if "param" in f.metadata}


def campaign_fields() -> tuple[str, ...]:
    """The fields a campaign spec may set (every parameter but the seed and the outputs)."""
    return tuple(n for n, f in spec_fields().items() if param(f).campaign)


@functools.cache
def _types() -> dict[str, Any]:
    return get_type_hints(EpisodeSpec)


def choices(name: str) -> tuple[str, ...] | None:
    """The values a ``Literal`` field allows, or None."""
    kind = _types()[name]
    return get_args(kind) if get_origin(kind) is Literal else None


def _optional(name: str) -> bool:
    return type(None) in get_args(_types()[name])


def input_type(name: str) -> type:
    """What field ``name`` is written as on a command line: int, float, Path, or str (a name or a code)."""
    kind = _types()[name]
    args = [a for a in get_args(kind) if a is not type(None)]
    base = args[0] if _optional(name) else kind
    return base if base in (int, float, Path) else str


def flag_or_name(name: str) -> str:
    """Where ``ego-sim run`` sets field ``name`` (its flag), for messages."""
    return param(spec_fields()[name]).flag or name


# ----------------------------------------------------------------------------- checking values


def show(value: Any) -> str:
    """A value as a message names it: ``a string 'x'``, ``a boolean true``, ``a list``."""
    kinds = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list", dict: "a table"}
    name = kinds.get(type(value), type(value).__name__)
    text = {True: "true", False: "false"}[value] if isinstance(value, bool) else repr(value)
    return f"{name} {text}" if len(text) <= 40 else name


def check_number(
    value: Any,
    where: str,
    *,
    integer: bool = False,
    at_least: float | None = None,
    above: float | None = None,
    below: float | None = None,
    at_most: float | None = None,
) -> Any:
    """A finite number (an int if ``integer``) in the given range, else a one-line UserError at ``where``."""
    if isinstance(value, bool) or not isinstance(value, int if integer else int | float):
        raise UserError(f"must be {'an integer' if integer else 'a number'}, got {show(value)}", where=where)
    number = value if integer else float(value)
    if not math.isfinite(number):
        raise UserError(f"must be finite, got {value}", where=where)
    for bound, ok, sign in (
        (at_least, lambda b: number >= b, ">="),
        (above, lambda b: number > b, ">"),
        (below, lambda b: number < b, "<"),
        (at_most, lambda b: number <= b, "<="),
    ):
        if bound is not None and not ok(bound):
            shown = str(int(bound)) if float(bound).is_integer() else f"{bound:g}"
            raise UserError(f"must be {sign} {shown}, got {value}", where=where)
    return number


def check_config(config: Any, where: str = "--config") -> str:
    """A paper scenario code: one letter T (free) or F (occupied) per region of :data:`CONFIG_REGIONS`."""
    if not isinstance(config, str) or not _CONFIG_RE.fullmatch(config):
        raise UserError(
            f"unknown scenario {config!r}",
            where=where,
            hint=f"use {len(CONFIG_REGIONS)} letters T (free) or F (occupied) in the order "
            f"{', '.join(CONFIG_REGIONS)}, e.g. FTFT",
        )
    return config


def check_band(band: Any, where: str = "--band", bands: Mapping[str, Band] = BANDS) -> Band:
    """A band by name (built-in, or in ``bands``), or a :class:`Band` whose numbers make sense."""
    if isinstance(band, str):
        if band not in bands:
            raise UserError(f"unknown speed band {band!r}", where=where, hint=f"use one of: {', '.join(bands)}")
        return bands[band]
    if not isinstance(band, Band):
        raise UserError(f"must be a band name, got {show(band)}", where=where)
    low, high = band.speed_mps
    check_number(low, f"{where}.speed_mps[0]", above=0)
    check_number(high, f"{where}.speed_mps[1]", at_least=low)
    cruise = check_number(band.ego_cruise_mps, f"{where}.ego_cruise_mps", above=0)
    return Band(band.name, (float(low), float(high)), cruise)


def _check_path(name: str, value: Any, where: str, search: Sequence[Path]) -> Path | None:
    p = param(spec_fields()[name])
    if value is None and _optional(name):
        return None
    if not isinstance(value, str | Path):
        raise UserError(f"must be a string, got {show(value)}", where=where)
    given = Path(value)
    if p.output == "file" and given.is_dir():
        raise UserError(f"{str(given)!r} is a folder", where=where, hint="give a file name")
    if p.output == "dir" and given.exists() and not given.is_dir():
        raise UserError(f"{str(given)!r} is a file", where=where, hint="give a folder")
    if p.file is None:
        return given
    if name == "net" and given.resolve() == default_net().resolve():
        return given  # ensure_net builds it when it is missing
    candidates = [given] if given.is_absolute() or not search else [Path(d) / given for d in search]
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        looked = f" (looked for {' or '.join(map(str, candidates))})" if search else ""
        raise UserError(f"{p.file} {str(value)!r} not found{looked}", where=where)
    if name == "net" and not (found.parent / VTYPE_FILE).is_file():
        raise UserError(f"the net needs its vehicle types in {VTYPE_FILE} beside it", where=where)
    return found.resolve() if search else found


def check_state(value: Any, where: str = "--state") -> State:
    """A state: ``"free_N=F,free_W=T"`` (a flag), a ``{fluent = bool}`` table (TOML), or (name, bool) pairs."""
    from ego_sim.states import parse_state

    if isinstance(value, str):
        return tuple(parse_state(value, where).items())
    if isinstance(value, Mapping):
        pairs = list(value.items())
    elif isinstance(value, tuple | list):
        pairs = [tuple(p) for p in value]
    else:
        raise UserError(f"must be a table of fluent = true/false, got {show(value)}", where=where)
    out: list[tuple[str, bool]] = []
    for pair in pairs:
        if len(pair) != 2 or not isinstance(pair[0], str) or not isinstance(pair[1], bool):
            raise UserError(
                f"{pair!r} is not fluent = true/false", where=where, hint="write e.g. {free_N = false, free_W = true}"
            )
        out.append((pair[0], pair[1]))
    return tuple(out)


def _check_rules(value: Any, where: str, search: Sequence[Path]) -> Path | LaneRules:
    """One rules file, or LANE=FILE pairs (``"0=a.pl,1=b.pl"``, a TOML table ``{0 = "a.pl"}`` or pairs)."""
    from ego_sim.rulebook import parse_rules

    if isinstance(value, str) and "=" in value:
        pairs: list[tuple[Any, Any]] = [(k, v) for k, v in parse_rules(value, where).items()]
    elif isinstance(value, Mapping):
        pairs = list(value.items())
    elif isinstance(value, tuple | list):
        pairs = [tuple(p) for p in value]
    else:
        return _check_path("rules", value, where, search)  # type: ignore[return-value]
    out: list[tuple[int, Path]] = []
    for lane, file in pairs:
        text = str(lane)
        if not text.isdigit():
            raise UserError(f"{text!r} is not a lane number", where=where, hint="lanes are 0 (rightmost), 1, 2")
        checked = _check_path("rules", file, f"{where}.{text}" if isinstance(value, Mapping) else where, search)
        out.append((int(text), checked))  # type: ignore[arg-type]
    if len({lane for lane, _ in out}) != len(out):
        raise UserError("a lane is given two rules files", where=where, hint="give each lane one file")
    return tuple(sorted(out))


def check_field(
    name: str,
    value: Any,
    *,
    where: str | None = None,
    bands: Mapping[str, Band] = BANDS,
    search: Sequence[Path] = (),
) -> Any:
    """Field ``name``'s value checked against the schema and made its type (a band name becomes the Band).

    ``value`` may come from TOML, from a flag or from Python. ``search``: folders a relative
    input file is looked for in (a campaign's folder, the repository); without it, the path as given.
    Raises one-line :class:`UserError` at ``where`` (default: the ``run`` flag).
    """
    where = where or flag_or_name(name)
    p = param(spec_fields()[name])
    if name == "config":
        return None if value is None else check_config(value, where)
    if name == "band":
        return check_band(value, where, bands)
    if name == "params":
        return check_params(value, where)
    if name == "policy" and (value is None or value in BUILTIN_POLICIES):
        return value
    if name == "policy":
        path = _check_path(name, value, where, search)
        return None if path is None else str(path)
    if name == "scenario" and value is not None:
        from ego_sim import scenarios

        if not isinstance(value, str):
            raise UserError(f"must be a scenario name, got {show(value)}", where=where)
        return scenarios.get(value, where).name
    if name == "rules":
        return _check_rules(value, where, search)
    if name == "state":
        return None if value is None else check_state(value, where)
    if name == "lanes":
        from ego_sim.traffic.net import check_lanes

        return check_lanes(check_number(value, where, integer=True), where)
    if value is None and _optional(name):
        return None
    allowed = choices(name)
    if allowed is not None:
        if value not in allowed:
            raise UserError(f"must be one of {', '.join(map(repr, allowed))}, got {show(value)}", where=where)
        return value
    if input_type(name) is Path:
        return _check_path(name, value, where, search)
    bounds = {"at_least": p.at_least, "above": p.above, "below": p.below, "at_most": p.at_most}
    return check_number(value, where, integer=input_type(name) is int, **bounds)


def check_params(value: Any, where: str) -> tuple[tuple[str, float, float], ...]:
    """Scenario parameters as (key, low, high): from ``k=v`` / ``k=low:high`` strings (``--param``), a TOML
    table ``{k = v, k = [low, high], scenario = {k = ...}}``, or that tuple already."""
    out: list[tuple[str, float, float]] = []

    def one(key: str, raw: Any, at: str) -> None:
        if isinstance(raw, dict):
            for k, v in raw.items():
                one(f"{key}.{k}", v, f"{at}.{k}")
            return
        if isinstance(raw, str):
            try:
                parts = [float(x) for x in raw.split(":")]
            except ValueError:
                raise UserError(f"{key}={raw!r} is not a number or low:high", where=where) from None
        else:
            parts = list(raw) if isinstance(raw, list | tuple) else [raw]
        if len(parts) == 1:
            parts = parts * 2
        if len(parts) != 2:
            raise UserError(f"{key} must be a number or [low, high], got {show(raw)}", where=at)
        low = check_number(parts[0], at)
        high = check_number(parts[1], at, at_least=low)
        out.append((key, float(low), float(high)))

    if isinstance(value, dict):
        for k, v in value.items():
            one(k, v, f"{where}.{k}")
    elif isinstance(value, list | tuple):
        for item in value:
            if isinstance(item, str):
                key, eq, raw = item.partition("=")
                if not eq or not key:
                    raise UserError(f"{item!r} is not k=v or k=low:high", where=where)
                one(key.strip(), raw.strip(), where)
            elif isinstance(item, tuple | list) and len(item) == 3 and isinstance(item[0], str):
                one(item[0], list(item[1:]), where)
            else:
                raise UserError(f"must be k=v entries, got {show(item)}", where=where)
    else:
        raise UserError(f"must be a table of scenario parameters, got {show(value)}", where=where)
    return tuple(out)


def policy_name(spec: EpisodeSpec) -> str:
    """The policy an episode drives with, as tables name it: a built-in's name or the rules file's stem."""
    if spec.policy in BUILTIN_POLICIES:
        return str(spec.policy)
    if spec.policy is not None:
        return Path(spec.policy).stem
    if isinstance(spec.rules, tuple):  # LANE=FILE pairs: every file once
        return "+".join(dict.fromkeys(Path(f).stem for _, f in spec.rules))
    return Path(spec.rules).stem


def check_relations(spec: EpisodeSpec, where: Callable[[str], str] = flag_or_name) -> None:
    """The checks between fields: what the kind needs, the step against the duration and the rates."""
    if spec.kind == "paper" and spec.config is None:
        raise UserError("a paper episode needs a scenario code", where=where("config"))
    if spec.kind == "state" and spec.state is None:
        raise UserError("a state episode needs a state", where=where("state"), hint="give fluent=T/F pairs")
    if spec.kind != "state" and spec.state is not None:
        raise UserError("a state is only for a state episode", where=where("state"), hint="leave out the config")
    if spec.lane >= spec.lanes:
        raise UserError(
            f"lane {spec.lane} does not exist on a {spec.lanes}-lane road",
            where=where("lane"),
            hint=f"lanes are numbered 0 (rightmost) to {spec.lanes - 1}",
        )
    if spec.kind == "density" and spec.density_veh_per_km_per_lane is None:
        raise UserError("a density episode needs a density", where=where("density_veh_per_km_per_lane"))
    if spec.kind == "scenarios" and spec.scenario is None:
        raise UserError("a scenarios episode needs a scenario", where=where("scenario"))
    if spec.params:
        from ego_sim import scenarios

        scenarios.check_params(spec.params, spec.scenario, where("params"))
    if spec.road_length_m is not None and Path(spec.net).resolve() != default_net().resolve():
        raise UserError("a road length builds its own net: give it or a net, not both", where=where("road_length_m"))
    step = spec.step_length_s
    if step > spec.duration_s:
        raise UserError(f"{step:g} s is longer than duration_s {spec.duration_s:g} s", where=where("step_length_s"))
    for name, f in spec_fields().items():
        what = param(f).per_step
        rate_hz = getattr(spec, name)
        if what is not None and rate_hz * step > 1.0 + TIME_TOLERANCE_S:
            raise UserError(
                f"{rate_hz:g} Hz is faster than one {what} per {step:g} s step",
                where=where(name),
                hint=f"lower {name} or step_length_s",
            )


def check_spec(spec: EpisodeSpec, where: Callable[[str], str] = flag_or_name) -> EpisodeSpec:
    """The one validator of an episode (``ego-sim run``, campaigns, the Python API): every field, then
    :func:`check_relations`. Returns the spec with each value in its type (ints made floats, ...)."""
    checked = {name: check_field(name, getattr(spec, name), where=where(name)) for name in spec_fields()}
    spec = replace(spec, **checked)
    check_relations(spec, where)
    return spec


# ----------------------------------------------------------------------------- the command line of an episode


def replay_command(spec: EpisodeSpec | Mapping[str, object]) -> str:
    """The ``ego-sim run`` command line that plays episode ``spec`` again (a spec, or an ``episodes.csv`` row).

    Every schema field with a flag whose value is not the default becomes that flag; the band by
    name (a campaign's own ``[bands.<name>]`` band has no flag: the command then plays the built-in
    band of that name, if there is one). Rows give every value as text; empty cells are unset; a
    row's ``policy`` is a built-in's name or the rules file's stem (the file is its ``rules``), and its
    ``params`` the ``k=v;k=low:high`` text, one ``--param`` each.
    """
    defaults = EpisodeSpec()
    if isinstance(spec, EpisodeSpec):
        values: dict[str, object] = {f.name: getattr(spec, f.name) for f in fields(spec)}
        values["params"] = parameter_columns(spec)["params"]
    else:
        values = dict(spec)
    words = ["ego-sim", "run"]
    for name, f in spec_fields().items():
        p = param(f)
        if p.flag is None or p.output is not None or name not in values:
            continue
        value = values[name]
        if isinstance(value, Band):
            value = value.name
        if value is None or value == "":
            continue
        if name == "params":
            words += [w for item in str(value).split(";") if item for w in (p.flag, item)]
            continue
        if name == "policy" and isinstance(spec, Mapping) and value not in BUILTIN_POLICIES:
            continue  # the rules file's stem: the row's rules cell names the file
        if name == "config" and values.get("kind") == "state":
            continue  # a state episode's config cell is its state's letters; --state gives the state
        if name != "config" and _same(field_text(value), getattr(defaults, name)):
            continue
        words += [p.flag, str(field_text(value))]
    return shlex.join(words)


def _same(value: object, default: object) -> bool:
    """A value (perhaps as CSV text) equals a field's default."""
    if isinstance(default, Band):
        default = default.name
    if isinstance(default, bool | int | float) and not isinstance(value, bool):
        try:
            return float(str(value)) == float(default)
        except ValueError:
            return False
    if isinstance(default, Path):
        return Path(str(value)).resolve() == default.resolve()
    return str(value) == str(default)


# ----------------------------------------------------------------------------- the result


IDENTITY = ("kind", "seed", "config", "band", "density_veh_per_km_per_lane", "perception")


def state_letters(state: State) -> str:
    """A state as its fluents' values in order, ``T``/``F`` (the ``config`` column of a state episode)."""
    return "".join("T" if v else "F" for _, v in state)


def _cell(spec: EpisodeSpec) -> str:
    if spec.kind == "paper":
        return spec.config or ""
    return state_letters(spec.state or ()) if spec.kind == "state" else ""


def field_text(value: Any) -> Any:
    """A parameter as an ``episodes.csv`` cell: paths and LANE=FILE pairs as text, a state as fluent=T/F pairs."""
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple) and value and all(isinstance(v, tuple) and len(v) == 2 for v in value):
        return ",".join(f"{k}={('T' if v else 'F') if isinstance(v, bool) else v}" for k, v in value)
    return value


"""The spec fields an :class:`EpisodeResult` holds as its own first fields (the CSV's first columns)."""


def parameter_columns(spec: EpisodeSpec) -> dict[str, object]:
    """The episode's other parameters as ``episodes.csv`` cells: the band's numbers, then every
    schema field but the identity and the outputs, in declaration order."""
    low, high = spec.band.speed_mps
    out: dict[str, object] = {"band_speed_low_mps": low, "band_speed_high_mps": high}
    out["ego_cruise_mps"] = spec.band.ego_cruise_mps
    for name, f in spec_fields().items():
        if name not in IDENTITY and param(f).output is None:
            value = getattr(spec, name)
            out[name] = field_text(value)
    out["policy"] = policy_name(spec)
    out["params"] = ";".join(f"{k}={lo:g}" if lo == hi else f"{k}={lo:g}:{hi:g}" for k, lo, hi in spec.params)
    return out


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
            config=_cell(spec),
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
