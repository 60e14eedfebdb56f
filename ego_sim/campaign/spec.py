"""Campaign specs: TOML files in ``campaigns/`` loaded into a frozen, validated :class:`CampaignSpec`.

A campaign is an episode *template* and a *sweep*. Every top-level key is either
one of the campaign's own keys or a field of :class:`~ego_sim.spec.EpisodeSpec`
(the same names, units and ranges as ``ego-sim run``'s flags). A field given one
value sets it for every episode; a field given a list is swept: the episodes are
every combination of the lists, times the repetitions::

    name = "sweep"                  # campaign name; the default output dir is reports/<name>/
    description = "..."             # free text, shown in the report
    seed = 2024                     # the campaign seed; every episode's seed derives from it
    repetitions = 10                # episodes per combination ...
    # seeds = [7, 8, 9]             # ... or, instead, these exact episode seeds in every combination
    episode_timeout_s = 900.0       # wall time after which a running episode is killed [s]
    sumo_output = "none"            # SUMO's FCD + replay per episode: "failures" (failed or crashed), "all", "none"
    video = "failures"              # the camera + top-down video per episode, in videos/: the same three choices

    kind = "paper"                  # "paper" (the occupancy scenarios) or "density" (SUMO flows)
    config = "all"                  # paper: "all", one code like "FTFT", or a list of codes
    band = ["slow", "fast"]         # speed bands (default: every band, built-in and defined below)
    # density_veh_per_km_per_lane = [5, 10, 20]   # density kind only
    rules = "rules/driving.pl"      # relative to the spec's folder, else to the project's data
    perception = "sensors"
    duration_s = 20.0
    gamma = [0.5, 0.9, 0.99]        # any other EpisodeSpec field, one value or a sweep:
    lidar_noise_std_m = [0.1, 0.3]  # step_length_s, decision_hz, camera_hz, lidar_hz,
                                    # camera_noise_std_frac, net, ...

    [bands.crawl]                   # a band of your own, beside the built-in slow and fast
    speed_mps = [1.0, 3.0]          # the other cars' speeds, uniform in [low, high] [m/s]
    ego_cruise_mps = 5.0            # the ego's cruise speed [m/s]

The older plural spellings ``configs``, ``bands = [...]`` and
``densities_veh_per_km_per_lane`` are the same keys. The scenario (or the
density) and the band always name an episode (``FTFT-slow-r03``,
``d20-fast-r01``); another field enters the episode's id and seed only when it
is swept (``FTFT-slow-gamma=0.5-r03``). Every mistake is one
:class:`~ego_sim.errors.UserError` line naming the file, the line in it, the
field and the problem.
"""

from __future__ import annotations

import difflib
import itertools
import logging
import math
import re
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ego_sim import vtypes
from ego_sim.errors import UserError
from ego_sim.paths import data_root
from ego_sim.seeding import derive_seed
from ego_sim.spec import ALL_CONFIGS, BANDS, EpisodeSpec, State, campaign_fields, param, spec_fields, state_letters
from ego_sim.types import Band
from ego_sim.validate import check_field, check_number, check_relations, show

log = logging.getLogger(__name__)

SUMO_OUTPUT_CHOICES: tuple[str, ...] = ("failures", "all", "none")
"""The values of ``sumo_output`` and ``video`` (see ``ego_sim.campaign.outputs``)."""

CAMPAIGN_KEYS = (
    "name", "description", "seed", "repetitions", "seeds", "episode_timeout_s", "bands", "sumo_output", "video",
)  # fmt: skip
"""The campaign's own keys; every other key is an :class:`EpisodeSpec` field (``bands`` may be either)."""

ALIASES = {
    "configs": "config",
    "bands": "band",
    "densities_veh_per_km_per_lane": "density_veh_per_km_per_lane",
    "scenarios": "scenario",
    "policies": "policy",
    "states": "state",
}
"""Plural spellings of fields (``bands`` only as a list: as tables it defines bands)."""

CELL = {"paper": "config", "density": "density_veh_per_km_per_lane", "scenarios": "scenario", "state": "state"}
"""The field whose values are a campaign kind's cells; the cell and the band always name an episode."""

MAX_EPISODES = 10_000_000
"""A campaign with more episodes is refused before it is expanded."""

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_BAND_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_BAND_KEYS = ("speed_mps", "ego_cruise_mps")


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """A validated campaign spec (see the module docstring for the TOML keys).

    Attributes:
        path: the TOML file it was read from.
        name: campaign name, also the default output folder ``reports/<name>/``.
        template: every episode's parameters before the sweep (seed and labels are set per episode).
        sweep: (field, values) of every swept field in expansion order: the band, the cell (config or
            density), then the other swept fields in :class:`EpisodeSpec` order.
        seed: campaign seed.
        repetitions: episodes per combination of the sweep.
        seeds: explicit episode seeds per combination (then ``repetitions == len(seeds)``), or empty.
        episode_timeout_s: wall-time limit of one episode in a worker [s].
        bands: the bands the spec defines under ``[bands.<name>]``.
        description: free text.
        sumo_output: which episodes keep SUMO's outputs in ``<out>/sumo/<episode_id>/``:
            ``"failures"`` (failed or crashed), ``"all"`` or ``"none"`` (``ego_sim.campaign.outputs``).
        video: which episodes get a video ``<out>/videos/<episode_id>.mp4``, the same three choices.
    """

    path: Path
    name: str
    template: EpisodeSpec
    sweep: tuple[tuple[str, tuple[Any, ...]], ...]
    seed: int
    repetitions: int
    seeds: tuple[int, ...]
    episode_timeout_s: float
    bands: tuple[Band, ...] = ()
    description: str = ""
    sumo_output: str = "none"
    video: str = "failures"
    unplaceable: frozenset[tuple[int, str, State]] = frozenset()
    """(lane, band, state) combinations of a ``states = "all"`` campaign that cannot be placed: not run."""

    @property
    def kind(self) -> str:
        return self.template.kind

    def values(self, name: str) -> tuple[Any, ...]:
        """Every value field ``name`` takes in the campaign (its sweep, or the template's one value)."""
        return dict(self.sweep).get(name, (getattr(self.template, name),))

    @property
    def n_episodes(self) -> int:
        if self.unplaceable:
            return len(expand(self))
        return math.prod(len(values) for _, values in self.sweep) * self.repetitions


# ----------------------------------------------------------------------------- locating fields


def _line_of(text: str, key: str, table: str = "") -> int | None:
    """The 1-based line where ``key`` is set in ``table`` ("" = top level) of TOML ``text``, or where
    the table ``[key]`` starts."""
    current = ""
    key_re = re.compile(r"""^\s*(?:"([^"]*)"|'([^']*)'|([A-Za-z0-9_-]+))\s*=""")
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped.startswith("["):
            current = stripped.strip("[] ").replace('"', "").replace("'", "")
            if current == (f"{table}.{key}" if table else key):
                return number
            continue
        m = key_re.match(line)
        if m and current == table and next(g for g in m.groups() if g is not None) == key:
            return number
    return None


class _Reader:
    """Where a key is, for one-line errors that name file, line and field."""

    def __init__(self, path: Path, text: str, data: dict[str, Any]):
        self.path = path
        self.text = text
        self.data = data

    def where(self, field: str) -> str:
        """``file:line: field`` (``field`` may be ``key[i]`` or ``table.name.key``)."""
        dotted = field.split("[", 1)[0].split(".")
        line = _line_of(self.text, dotted[-1], ".".join(dotted[:-1]))
        return f"{self.path}:{line}: {field}" if line else f"{self.path}: {field}"

    def fail(self, field: str, problem: str, hint: str | None = None) -> UserError:
        return UserError(problem, where=self.where(field), hint=hint)

    def string(self, key: str, default: str | None = None) -> str:
        if key not in self.data:
            if default is None:
                raise UserError(f"missing required key {key!r}", where=str(self.path))
            return default
        value = self.data[key]
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {show(value)}")
        return value

    def number(self, key: str, default: Any, **bounds: Any) -> Any:
        return check_number(self.data.get(key, default), self.where(key), **bounds)


# ----------------------------------------------------------------------------- loading


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec; raises :class:`UserError` with one line for any mistake."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(
            "campaign spec not found", where=path, hint="pass a TOML file such as campaigns/paper.toml"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read campaign spec: {exc}", where=path) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"not valid TOML: {exc}", where=path) from None
    return parse_spec(data, path=path, text=text)


def parse_spec(data: dict[str, Any], *, path: Path, text: str = "") -> CampaignSpec:
    """Validate already-parsed TOML ``data`` (``text`` is the source, used to find line numbers)."""
    r = _Reader(path, text, data)
    fields = set(campaign_fields())
    known = tuple(dict.fromkeys((*CAMPAIGN_KEYS, *ALIASES, *campaign_fields())))
    for key in data:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"known keys: {', '.join(known)}"
            raise r.fail(key, f"unknown key {key!r}", hint=hint)

    name = r.string("name")
    if not _NAME_RE.fullmatch(name):
        raise r.fail("name", f"{name!r} is not a usable folder name", hint="use letters, digits, '_', '-', '.'")
    custom = _custom_bands(r)
    bands = {**BANDS, **{b.name: b for b in custom}}
    keys = _keys(r, fields)  # field -> the key it is written as

    search = (path.parent, data_root())  # a relative file: beside the spec, else the project's

    def values(field: str) -> Any:
        """The field's checked value, or a tuple of its checked values when the spec lists several."""
        key = keys[field]
        raw = data[key]
        if field == "config" and raw == "all":
            return ALL_CONFIGS
        if field == "scenario" and raw == "all":
            from ego_sim import scenarios

            return scenarios.names()
        if field == "params" and isinstance(raw, dict):
            return check_field(field, raw, where=r.where(key), bands=bands, search=search)
        if field == "state" and raw == "all":
            return "all"  # every placeable state: below, once the road and the rules are known
        if not isinstance(raw, list):
            return check_field(field, raw, where=r.where(key), bands=bands, search=search)
        if not param(spec_fields()[field]).sweep:
            raise r.fail(key, "cannot be swept: give one value")
        if not raw:
            raise r.fail(key, "must not be empty")
        out = tuple(
            check_field(field, v, where=r.where(f"{key}[{i}]"), bands=bands, search=search) for i, v in enumerate(raw)
        )
        for i, v in enumerate(out):
            if v in out[:i]:
                raise r.fail(f"{key}[{i}]", f"{raw[i]!r} is listed twice")
        return out

    given = {field: values(field) for field in keys}
    kind = given.pop("kind", EpisodeSpec().kind)
    cell = CELL[kind]
    for other_kind, other_cell in CELL.items():
        if other_kind != kind and other_cell in keys:
            problem = {
                "density": "only a density campaign has densities",
                "scenarios": "only a scenarios campaign has library scenarios",
                "state": "only a state campaign has states",
                "paper": f"a {kind} campaign has no paper scenarios",
            }[other_kind]
            hint = f"remove {keys[other_cell]!r}" if other_kind == "paper" else f"kind = {other_kind!r}"
            raise r.fail(keys[other_cell], problem, hint=hint)
    if kind == "density" and cell not in given:
        raise UserError("missing required key 'density_veh_per_km_per_lane'", where=str(path))
    if kind == "scenarios" and cell not in given:
        from ego_sim import scenarios

        given[cell] = scenarios.names()
    if kind == "state" and cell not in given:
        raise UserError(
            "missing required key 'states'", where=str(path), hint='give states = "all" or a list of {fluent = bool}'
        )
    unplaceable: frozenset[tuple[int, str, State]] = frozenset()
    if kind == "state":
        listed = given["state"]
        if listed != "all" and listed and listed[0] and isinstance(listed[0][0], str):
            listed = (listed,)  # one state table, not a list of them
        given["state"], unplaceable = _placeable_states(r, keys, given, bands, None if listed == "all" else listed)
    axes = {
        "band": _as_tuple(given.pop("band", tuple(bands.values()))),
        cell: _as_tuple(given.pop(cell, ALL_CONFIGS)),
        **{f: v for f, v in given.items() if _swept(f, v)},
    }
    order = ["band", cell, *(f for f in spec_fields() if f in axes and f not in ("band", cell))]
    sweep = tuple((f, axes[f]) for f in order)
    template = replace(EpisodeSpec(), kind=kind, config=None, **{f: v for f, v in given.items() if not _swept(f, v)})
    _check_ids(r, keys, sweep)
    if kind == "density":
        _warn_beyond_jam(r, keys[cell], axes[cell], Path(template.net).parent)
    first = {"band": axes["band"][0], cell: axes[cell][0]}
    for combination in _relation_combinations(sweep):
        check_relations(replace(template, **first, **combination), where=lambda f: r.where(keys.get(f, f)))

    if "repetitions" in data and "seeds" in data:
        raise r.fail("seeds", "give either 'repetitions' or 'seeds', not both")
    seeds: tuple[int, ...] = ()
    if "seeds" in data:
        if not isinstance(data["seeds"], list) or not data["seeds"]:
            raise r.fail("seeds", f"must be a list of episode seeds, got {show(data['seeds'])}")
        seeds = tuple(check_field("seed", v, where=r.where(f"seeds[{i}]")) for i, v in enumerate(data["seeds"]))
        repetitions = len(seeds)
    else:
        repetitions = r.number("repetitions", 1, integer=True, at_least=1)
    spec = CampaignSpec(
        path=path,
        name=name,
        template=template,
        sweep=sweep,
        seed=r.number("seed", 0, integer=True, at_least=0),
        repetitions=repetitions,
        seeds=seeds,
        episode_timeout_s=r.number("episode_timeout_s", 900.0, above=0),
        bands=custom,
        description=r.string("description", ""),
        sumo_output=_outputs(r, "sumo_output", "none"),
        video=_outputs(r, "video", "failures"),
        unplaceable=unplaceable,
    )
    if spec.n_episodes > MAX_EPISODES:
        raise r.fail(
            "seeds" if seeds else "repetitions",
            f"the campaign has {spec.n_episodes} episodes, more than the limit of {MAX_EPISODES}",
            hint="sweep fewer values or run fewer repetitions",
        )
    return spec


def _swept(field: str, value: Any) -> bool:
    """A field given several values (the scenario parameters are one value: a tuple of ranges; so is a
    ``[rules]`` table of one file per lane)."""
    return isinstance(value, tuple) and field != "params" and not (field == "rules" and _is_lane_rules(value))


def _outputs(r: _Reader, key: str, default: str) -> str:
    choice = r.string(key, default)
    if choice not in SUMO_OUTPUT_CHOICES:
        raise r.fail(key, f"must be one of {', '.join(map(repr, SUMO_OUTPUT_CHOICES))}, got {choice!r}")
    return choice


def _warn_beyond_jam(r: _Reader, key: str, densities: tuple[Any, ...], net_dir: Path) -> None:
    """A warning for each density no lane can hold: SUMO's cars standing minGap apart are fewer per km."""
    car = vtypes.car(net_dir)
    jam = car.jam_density_veh_per_km
    for i, density in enumerate(densities):
        if float(density) >= jam:
            where = r.where(key if len(densities) == 1 else f"{key}[{i}]")
            log.warning(
                "%s: %g veh/km/lane is beyond the jam density, %.0f veh/km/lane (%g m cars %g m apart): "
                "SUMO cannot place that many cars and these episodes will fail",
                where, float(density), jam, car.length_m, car.min_gap_m,
            )  # fmt: skip


def _keys(r: _Reader, fields: set[str]) -> dict[str, str]:
    """Which key the spec writes each episode field as (its name, or an older plural)."""
    keys: dict[str, str] = {}
    for key in r.data:
        field = ALIASES.get(key, key)
        if key == "bands" and isinstance(r.data[key], dict):
            continue  # [bands.<name>] tables define bands
        if field not in fields:
            continue
        if field in keys:
            raise r.fail(key, f"give either {keys[field]!r} or {key!r}, not both")
        keys[field] = key
    return keys


def _is_lane_rules(value: Any) -> bool:
    """A ``[rules]`` table (one file per lane) is one value, not a sweep of files."""
    return bool(value) and all(isinstance(v, tuple) and len(v) == 2 and isinstance(v[0], int) for v in value)


def _placeable_states(
    r: _Reader, keys: dict[str, str], given: dict[str, Any], bands: dict[str, Band], listed: tuple[State, ...] | None
) -> tuple[tuple[State, ...], frozenset[tuple[int, str, State]]]:
    """The states of a state campaign, and the (lane, band, state) combinations that cannot be placed (a car
    asked for beyond the road's edge, a fluent the lane's model does not have, ...): those are not run.

    ``listed``: the spec's list of states, or None for ``states = "all"``: every combination of the region
    fluents of each lane's model. A listed state that can be placed nowhere is refused."""
    import numpy as np

    from ego_sim import states as placing
    from ego_sim import vocabulary as voc
    from ego_sim.episode import rules_by_lane
    from ego_sim.traffic.net import net_path, read_road

    for field in ("rules", "vocabulary", "lanes", "net"):
        if isinstance(given.get(field), tuple) and not (field == "rules" and _is_lane_rules(given[field])):
            raise r.fail(keys[field], "cannot be swept in a state campaign", hint="give one value")
    default = EpisodeSpec()
    rules = rules_by_lane(given.get("rules", default.rules))
    n_lanes = given.get("lanes", default.lanes)
    lanes = _as_tuple(given.get("lane", default.lane))
    band_values = _as_tuple(given.get("band", tuple(bands.values())))
    road = read_road(net_path(lanes=n_lanes))
    all_states: list[State] = []
    placeable: set[tuple[int, str, State]] = set()
    for lane in lanes:
        file = rules.get(lane, rules.get(None))
        if file is None:
            raise r.fail(keys.get("rules", "rules"), f"no rules file for lane {lane}")
        vocabulary = voc.for_rules(file, given.get("vocabulary"))
        names = [f.name for f in vocabulary.region_fluents]
        candidates = listed or [
            tuple(zip(names, bits, strict=True)) for bits in itertools.product((True, False), repeat=len(names))
        ]
        for state in candidates:
            if state not in all_states:
                all_states.append(state)
            for band in band_values:
                try:
                    full = placing.complete(vocabulary, dict(state), lane=lane, n_lanes=n_lanes)
                    placing.place(vocabulary, full, band, road, np.random.default_rng(0), lane=lane)
                except UserError:
                    continue
                placeable.add((lane, band.name, state))
    unplaceable = frozenset(
        (lane, band.name, state)
        for lane in lanes
        for band in band_values
        for state in all_states
        if (lane, band.name, state) not in placeable
    )
    for i, state in enumerate(listed or ()):
        if not any(state == p[2] for p in placeable):
            lane, band = lanes[0], band_values[0]
            try:  # the placement's own words for why
                file = rules.get(lane, rules.get(None))
                vocabulary = voc.for_rules(file, given.get("vocabulary"))  # type: ignore[arg-type]
                full = placing.complete(vocabulary, dict(state), lane=lane, n_lanes=n_lanes, where=keys["state"])
                placing.place(vocabulary, full, band, road, np.random.default_rng(0), lane=lane, where=keys["state"])
            except UserError as exc:
                raise r.fail(f"{keys['state']}[{i}]", f"can be placed in no lane: {exc.message}") from None
    return tuple(s for s in all_states if any(s == p[2] for p in placeable)), unplaceable


def _as_tuple(value: Any) -> tuple[Any, ...]:
    return value if isinstance(value, tuple) else (value,)


def _custom_bands(r: _Reader) -> tuple[Band, ...]:
    """The bands defined under ``[bands.<name>]``."""
    tables = r.data.get("bands")
    if not isinstance(tables, dict):
        return ()
    out = []
    for name, table in tables.items():
        where = f"bands.{name}"
        if not isinstance(table, dict):
            raise r.fail(where, f"must be a table with {' and '.join(_BAND_KEYS)}, got {show(table)}")
        if not _BAND_NAME_RE.fullmatch(name):
            raise r.fail(where, f"{name!r} is not a usable band name", hint="use letters, digits and '_'")
        if name in BANDS:
            raise r.fail(where, f"{name!r} is a built-in band", hint="give yours another name")
        for key in table:
            if key not in _BAND_KEYS:
                raise r.fail(f"{where}.{key}", f"unknown key {key!r}", hint=f"a band has {' and '.join(_BAND_KEYS)}")
        for key in _BAND_KEYS:
            if key not in table:
                raise r.fail(where, f"missing {key!r}")
        speeds = table["speed_mps"]
        if not isinstance(speeds, list) or len(speeds) != 2:
            raise r.fail(f"{where}.speed_mps", f"must be [low, high] in m/s, got {show(speeds)}")
        low = check_number(speeds[0], r.where(f"{where}.speed_mps[0]"), above=0)
        high = check_number(speeds[1], r.where(f"{where}.speed_mps[1]"), at_least=low)
        cruise = check_number(table["ego_cruise_mps"], r.where(f"{where}.ego_cruise_mps"), above=0)
        out.append(Band(name, (low, high), cruise))
    return tuple(out)


def _relation_combinations(sweep: tuple[tuple[str, tuple[Any, ...]], ...]) -> Iterator[dict[str, Any]]:
    """Every combination of the swept fields :func:`~ego_sim.validate.check_relations` compares
    (step, duration, rates); the cells and the band are never None, so they do not matter to it."""
    related = [(f, v) for f, v in sweep if f in ("step_length_s", "duration_s") or param(spec_fields()[f]).per_step]
    for combination in itertools.product(*(values for _, values in related)):
        yield dict(zip((f for f, _ in related), combination, strict=True))


def _check_ids(r: _Reader, keys: dict[str, str], sweep: tuple[tuple[str, tuple[Any, ...]], ...]) -> None:
    """Two values of a swept field must not name an episode alike (0.1 and 0.10000001, a/x.net.xml and b/x.net.xml)."""
    for field, values in sweep:
        texts = [repr(v) if field == "state" else id_text(v) for v in values]
        for i, text in enumerate(texts):
            if text in texts[:i]:
                raise r.fail(
                    f"{keys.get(field, field)}[{i}]", f"gives the same episode id {text!r} as an earlier value"
                )


# ----------------------------------------------------------------------------- expansion


def id_text(value: Any) -> str:
    """A swept value as it appears in an episode id: ``0.5``, ``slow``, ``road.net.xml``."""
    if isinstance(value, Band):
        return value.name
    if isinstance(value, Path):
        return value.name
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str) and value.endswith(".pl"):  # a policy's rules file
        return Path(value).stem
    return str(value)


SAME_SEEDS = ("policy",)
"""Swept fields that name an episode but leave its seed alone: every policy drives the same scenarios."""


def episode_id(cell: str, band: str, repetition: int, swept: tuple[str, ...] = ()) -> str:
    """The identity of one episode within a campaign, e.g. ``FTFT-slow-r03``, ``d20-fast-r01``, or with
    swept fields ``FTFT-slow-gamma=0.5-lidar_noise_std_m=0.3-r03``."""
    return "-".join((cell, band, *swept, f"r{repetition:02d}"))


def _cell_text(kind: str, value: Any) -> str:
    if kind == "state":
        return state_letters(value)
    return f"d{value:g}" if kind == "density" else str(value)


def expand(spec: CampaignSpec) -> list[EpisodeSpec]:
    """Every episode of the campaign, in canonical order (band, cell, other swept fields, repetition).

    Each episode's seed is ``derive_seed(campaign seed, kind, cell, band, *swept, repetition)`` where
    the cell is the scenario code or ``d<density>`` and ``swept`` the ``field=value`` texts of the
    other swept fields (none in the paper's and the density campaigns) but the policy (:data:`SAME_SEEDS`: every
    policy meets the same scenarios); with ``seeds = [...]`` the listed seed is used as is.
    """
    (_, bands), (cell_field, cells), *others = spec.sweep
    out: list[EpisodeSpec] = []
    for band, cell, *combination in itertools.product(bands, cells, *(values for _, values in others)):
        swept = tuple(f"{f}={id_text(v)}" for (f, _), v in zip(others, combination, strict=True))
        seeded = tuple(t for (f, _), t in zip(others, swept, strict=True) if f not in SAME_SEEDS)
        changes = {"band": band, cell_field: cell, **{f: v for (f, _), v in zip(others, combination, strict=True)}}
        cell_text = _cell_text(spec.kind, cell)
        if (changes.get("lane", spec.template.lane), band.name, cell) in spec.unplaceable:
            continue
        for rep in range(spec.repetitions):
            seed = (
                spec.seeds[rep] if spec.seeds else derive_seed(spec.seed, spec.kind, cell_text, band.name, *seeded, rep)
            )
            labels = (
                ("campaign", spec.name),
                ("episode_id", episode_id(cell_text, band.name, rep, swept)),
                ("repetition", str(rep)),
            )
            out.append(replace(spec.template, seed=seed, labels=labels, **changes))
    return out


def label(episode: EpisodeSpec, key: str) -> str:
    """One of an episode's labels (``campaign``, ``episode_id``, ``repetition``)."""
    return dict(episode.labels).get(key, "")
