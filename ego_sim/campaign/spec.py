"""Campaign specs: TOML files in ``campaigns/`` loaded into a frozen, validated :class:`CampaignSpec`.

A spec is flat: every key is top level. Keys (units in the names)::

    name = "paper"                  # campaign name; the default output dir is reports/<name>/
    description = "..."             # free text, shown in the report
    kind = "paper"                  # "paper" (the 16 occupancy scenarios) or "density" (SUMO flows)
    rules = "rules/driving.pl"      # relative to the spec's folder, else to the repository
    perception = "sensors"          # "sensors" or "ground_truth"
    duration_s = 20.0               # simulated time limit of one episode [s]
    seed = 2024                     # the campaign seed; every episode's seed derives from it
    repetitions = 10                # episodes per cell (config x band, or density x band) ...
    # seeds = [7, 8, 9]             # ... or, instead, these exact episode seeds in every cell
    configs = "all"                 # "all" or a list of codes like "FTFT" (paper kind)
    bands = ["slow", "fast"]
    densities_veh_per_km_per_lane = [5, 10, 20]   # density kind only
    step_length_s = 0.05            # SUMO / co-simulation step [s]
    decision_hz = 10.0              # how often the policy is consulted [Hz]
    episode_timeout_s = 900.0       # wall time after which a running episode is killed [s]

Every mistake is one :class:`~ego_sim.errors.UserError` line naming the file, the line
in it, the field and the problem.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

from ego_sim.errors import UserError
from ego_sim.paths import data_file
from ego_sim.seeding import derive_seed
from ego_sim.spec import ALL_CONFIGS, BANDS, EpisodeSpec, PerceptionMode, check_band, check_config

CampaignKind = Literal["paper", "density"]

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """A validated campaign spec (see the module docstring for the TOML keys).

    Attributes:
        path: the TOML file it was read from.
        name: campaign name, also the default output folder ``reports/<name>/``.
        kind: ``"paper"`` or ``"density"``.
        rules: the rules file, resolved to an absolute path.
        perception: ``"sensors"`` or ``"ground_truth"``.
        duration_s: simulated time limit of one episode [s].
        seed: campaign seed.
        repetitions: episodes per cell.
        seeds: explicit episode seeds per cell (then ``repetitions == len(seeds)``), or empty.
        configs: paper scenario codes (empty for density campaigns).
        bands: speed bands.
        densities_veh_per_km_per_lane: traffic densities (empty for paper campaigns) [veh/km/lane].
        step_length_s: SUMO step [s].
        decision_hz: decision rate [Hz].
        episode_timeout_s: wall-time limit of one episode in a worker [s].
        description: free text.
    """

    path: Path
    name: str
    kind: CampaignKind
    rules: Path
    perception: PerceptionMode
    duration_s: float
    seed: int
    repetitions: int
    seeds: tuple[int, ...]
    configs: tuple[str, ...]
    bands: tuple[str, ...]
    densities_veh_per_km_per_lane: tuple[float, ...]
    step_length_s: float
    decision_hz: float
    episode_timeout_s: float
    description: str = ""

    @property
    def n_episodes(self) -> int:
        cells = len(self.configs) if self.kind == "paper" else len(self.densities_veh_per_km_per_lane)
        return cells * len(self.bands) * self.repetitions


# ----------------------------------------------------------------------------- locating fields


def _line_of(text: str, field: str) -> int | None:
    """The 1-based line where top-level key ``field`` is set in TOML ``text``, if it can be found."""
    table = ""
    key_re = re.compile(r"""^\s*(?:"([^"]*)"|'([^']*)'|([A-Za-z0-9_-]+))\s*=""")
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped.startswith("["):
            table = stripped.strip("[] ")
            continue
        m = key_re.match(line)
        if m and table == "" and next(g for g in m.groups() if g is not None) == field:
            return number
    return None


class _Reader:
    """Reads typed fields from the parsed TOML, raising one-line errors that name file, line and field."""

    def __init__(self, path: Path, text: str, data: dict[str, Any]):
        self.path = path
        self.text = text
        self.data = data

    def fail(self, field: str, problem: str, hint: str | None = None) -> UserError:
        top = field.split("[", 1)[0]
        line = _line_of(self.text, top)
        where = f"{self.path}:{line}: {field}" if line else f"{self.path}: {field}"
        return UserError(problem, where=where, hint=hint)

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        if key not in self.data:
            if default is _REQUIRED:
                raise UserError(f"missing required key {key!r}", where=str(self.path))
            return default
        return self.data[key]

    def string(self, key: str, default: Any = None) -> str:
        value = self._get(key, _REQUIRED if default is None else default)
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {_show(value)}")
        return value

    def choice(self, key: str, options: tuple[str, ...], default: str) -> str:
        value = self.string(key, default)
        if value not in options:
            raise self.fail(key, f"must be one of {', '.join(map(repr, options))}, got {value!r}")
        return value

    def integer(self, key: str, default: Any, *, minimum: int) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {_show(value)}")
        if value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value}")
        return value

    def number(self, key: str, default: Any, *, positive: bool = True) -> float:
        value = self._get(key, default)
        return self._number(key, value, positive=positive)

    def _number(self, field: str, value: Any, *, positive: bool) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(field, f"must be a number, got {_show(value)}")
        number = float(value)
        if not math.isfinite(number):
            raise self.fail(field, f"must be finite, got {value}")
        if positive and number <= 0:
            raise self.fail(field, f"must be > 0, got {value}")
        return number

    def array(self, key: str, default: Any, item: Callable[[str, Any], Any]) -> tuple[Any, ...]:
        value = self._get(key, default)
        if not isinstance(value, list):
            raise self.fail(key, f"must be a list, got {_show(value)}")
        if not value:
            raise self.fail(key, "must not be empty")
        out = tuple(item(f"{key}[{i}]", v) for i, v in enumerate(value))
        seen: set[Any] = set()
        for i, v in enumerate(out):
            if v in seen:
                raise self.fail(f"{key}[{i}]", f"{v!r} is listed twice")
            seen.add(v)
        return out


_REQUIRED: Any = object()


def _show(value: Any) -> str:
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list", dict: "a table"}
    name = kind.get(type(value), type(value).__name__)
    text = repr(value)
    return f"{name} {text}" if len(text) <= 40 else name


# ----------------------------------------------------------------------------- loading

_KEYS = (
    "name",
    "description",
    "kind",
    "rules",
    "perception",
    "duration_s",
    "seed",
    "repetitions",
    "seeds",
    "configs",
    "bands",
    "densities_veh_per_km_per_lane",
    "step_length_s",
    "decision_hz",
    "episode_timeout_s",
)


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
    for key in data:
        if key not in _KEYS:
            close = [k for k in _KEYS if k.split("_")[0] == key.split("_")[0]]
            hint = f"did you mean {close[0]!r}?" if close else f"known keys: {', '.join(_KEYS)}"
            raise r.fail(key, f"unknown key {key!r}", hint=hint)

    name = r.string("name")
    if not _NAME_RE.match(name):
        raise r.fail("name", f"{name!r} is not a usable folder name", hint="use letters, digits, '_', '-', '.'")
    kind = cast(CampaignKind, r.choice("kind", ("paper", "density"), "paper"))
    perception = cast(PerceptionMode, r.choice("perception", ("sensors", "ground_truth"), "sensors"))
    rules = _resolve_rules(r, path)

    if r.has("repetitions") and r.has("seeds"):
        raise r.fail("seeds", "give either 'repetitions' or 'seeds', not both")
    seeds: tuple[int, ...] = ()
    if r.has("seeds"):
        seeds = r.array("seeds", None, lambda f, v: _int_item(r, f, v))
        repetitions = len(seeds)
    else:
        repetitions = r.integer("repetitions", 1, minimum=1)

    def band_item(field: str, value: Any) -> str:
        if not isinstance(value, str):
            raise r.fail(field, f"must be a string, got {_show(value)}")
        if value not in BANDS:
            raise r.fail(field, f"unknown speed band {value!r}", hint=f"use one of: {', '.join(BANDS)}")
        return check_band(value, where=field)

    bands = r.array("bands", list(BANDS), band_item)

    configs: tuple[str, ...] = ()
    densities: tuple[float, ...] = ()
    if kind == "paper":
        if r.has("densities_veh_per_km_per_lane"):
            raise r.fail(
                "densities_veh_per_km_per_lane", "only a density campaign has densities", hint="kind = 'density'"
            )
        configs = _configs(r)
    else:
        if r.has("configs"):
            raise r.fail("configs", "a density campaign has no paper scenarios", hint="remove 'configs'")
        densities = r.array("densities_veh_per_km_per_lane", _REQUIRED, lambda f, v: r._number(f, v, positive=True))

    spec = CampaignSpec(
        path=path,
        name=name,
        kind=kind,
        rules=rules,
        perception=perception,
        duration_s=r.number("duration_s", 20.0),
        seed=r.integer("seed", 0, minimum=0),
        repetitions=repetitions,
        seeds=seeds,
        configs=configs,
        bands=bands,
        densities_veh_per_km_per_lane=densities,
        step_length_s=r.number("step_length_s", 0.05),
        decision_hz=r.number("decision_hz", 10.0),
        episode_timeout_s=r.number("episode_timeout_s", 900.0),
        description=r.string("description", ""),
    )
    if spec.decision_hz * spec.step_length_s > 1.0 + 1e-9:
        raise r.fail(
            "decision_hz",
            f"{spec.decision_hz:g} Hz is faster than one decision per {spec.step_length_s:g} s step",
            hint="lower decision_hz or step_length_s",
        )
    if spec.step_length_s > spec.duration_s:
        raise r.fail("step_length_s", f"{spec.step_length_s:g} s is longer than duration_s {spec.duration_s:g} s")
    return spec


def _int_item(r: _Reader, field: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise r.fail(field, f"must be an integer, got {_show(value)}")
    if not 0 <= value < 2**31:
        raise r.fail(field, f"must be in [0, 2^31), got {value}")
    return value


def _configs(r: _Reader) -> tuple[str, ...]:
    if not r.has("configs") or r.data["configs"] == "all":
        return ALL_CONFIGS
    if isinstance(r.data["configs"], str):
        raise r.fail("configs", f'must be "all" or a list of codes, got {r.data["configs"]!r}')

    def item(field: str, value: Any) -> str:
        if not isinstance(value, str):
            raise r.fail(field, f"must be a string, got {_show(value)}")
        try:
            return check_config(value, where=field)
        except UserError as exc:
            raise r.fail(field, exc.message, hint=exc.hint) from None

    return r.array("configs", None, item)


def _resolve_rules(r: _Reader, path: Path) -> Path:
    value = r.string("rules", "rules/driving.pl")
    given = Path(value)
    candidates = [given] if given.is_absolute() else [path.parent / given, data_file(given)]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    tried = " or ".join(str(c) for c in candidates)
    raise r.fail("rules", f"rules file {value!r} not found (looked for {tried})")


# ----------------------------------------------------------------------------- expansion


def episode_id(cell: str, band: str, repetition: int) -> str:
    """The identity of one episode within a campaign, e.g. ``FTFT-slow-r03`` or ``d20-fast-r01``."""
    return f"{cell}-{band}-r{repetition:02d}"


def _density_cell(density: float) -> str:
    return f"d{density:g}"


def expand(spec: CampaignSpec) -> list[EpisodeSpec]:
    """Every episode of the campaign, in canonical order (band, cell, repetition).

    Each episode's seed is ``derive_seed(campaign seed, kind, cell, band, repetition)`` where the
    cell is the scenario code or the density; with ``seeds = [...]`` the listed seed is used as is.
    """
    cells: list[tuple[str, str | None, float | None]]
    if spec.kind == "paper":
        cells = [(c, c, None) for c in spec.configs]
    else:
        cells = [(_density_cell(d), None, d) for d in spec.densities_veh_per_km_per_lane]
    out: list[EpisodeSpec] = []
    for band in spec.bands:
        for cell, config, density in cells:
            for rep in range(spec.repetitions):
                seed = spec.seeds[rep] if spec.seeds else derive_seed(spec.seed, spec.kind, cell, band, rep)
                labels = (
                    ("campaign", spec.name),
                    ("episode_id", episode_id(cell, band, rep)),
                    ("repetition", str(rep)),
                )
                out.append(
                    EpisodeSpec(
                        kind=spec.kind,
                        seed=seed,
                        config=config,
                        band=band,
                        density_veh_per_km_per_lane=density,
                        duration_s=spec.duration_s,
                        rules=spec.rules,
                        perception=spec.perception,
                        step_length_s=spec.step_length_s,
                        decision_hz=spec.decision_hz,
                        labels=labels,
                    )
                )
    return out


def label(episode: EpisodeSpec, key: str) -> str:
    """One of an episode's labels (``campaign``, ``episode_id``, ``repetition``)."""
    return dict(episode.labels).get(key, "")
