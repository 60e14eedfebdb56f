"""What one episode is asked to do: :class:`EpisodeSpec`.

With :class:`ego_sim.result.EpisodeResult`, what it reports, it is the whole contract
between the episode runner (``ego_sim.episode.run_episode``) and everything that drives
many episodes (``ego_sim.campaign``) or prints one (``ego_sim.cli``).

:class:`EpisodeSpec` is also the schema of an episode's parameters: each field
carries a :class:`Param` (what it means, its range, its ``ego-sim run`` flag,
whether a campaign may set and sweep it). The campaign spec reader, the
``run`` command's flags, the one validator :func:`ego_sim.validate.check_spec`, the campaign
record and the columns of ``episodes.csv`` all read it from there, so a new
episode parameter is one new field.
"""

from __future__ import annotations

import functools
import shlex
from collections.abc import Mapping
from dataclasses import Field, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from ego_sim import paths
from ego_sim.policy import DEFAULT_GAMMA
from ego_sim.types import CONFIG_REGIONS, Band, CameraSpec, LidarSpec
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
            from ego_sim.validate import check_band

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


def optional(name: str) -> bool:
    return type(None) in get_args(_types()[name])


def input_type(name: str) -> type:
    """What field ``name`` is written as on a command line: int, float, Path, or str (a name or a code)."""
    kind = _types()[name]
    args = [a for a in get_args(kind) if a is not type(None)]
    base = args[0] if optional(name) else kind
    return base if base in (int, float, Path) else str


def flag_or_name(name: str) -> str:
    """Where ``ego-sim run`` sets field ``name`` (its flag), for messages."""
    return param(spec_fields()[name]).flag or name


def policy_name(spec: EpisodeSpec) -> str:
    """The policy an episode drives with, as tables name it: a built-in's name or the rules file's stem."""
    if spec.policy in BUILTIN_POLICIES:
        return str(spec.policy)
    if spec.policy is not None:
        return Path(spec.policy).stem
    if isinstance(spec.rules, tuple):  # LANE=FILE pairs: every file once
        return "+".join(dict.fromkeys(Path(f).stem for _, f in spec.rules))
    return Path(spec.rules).stem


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
    if isinstance(default, Path):  # the same text names the same file, without the file system's answer
        return str(value) == str(default) or Path(str(value)).resolve() == default.resolve()
    return str(value) == str(default)


# ----------------------------------------------------------------------------- the columns of an episode


IDENTITY = ("kind", "seed", "config", "band", "density_veh_per_km_per_lane", "perception")
"""The spec fields an :class:`~ego_sim.result.EpisodeResult` holds as its own first fields (the CSV's first columns)."""


def state_letters(state: State) -> str:
    """A state as its fluents' values in order, ``T``/``F`` (the ``config`` column of a state episode)."""
    return "".join("T" if v else "F" for _, v in state)


def cell_of(spec: EpisodeSpec) -> str:
    """The ``config`` column of an episode: its scenario code, its state's letters, or empty."""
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
