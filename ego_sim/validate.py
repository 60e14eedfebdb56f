"""The one validator of an episode's parameters (:func:`check_spec`) and the checks of single values.

``ego-sim run``, campaign specs and the Python API all go through :func:`check_spec`, which
reads each field's range and type from the schema (:class:`ego_sim.spec.Param`), so a value
is refused with the same one line wherever it was given.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ego_sim.clock import TIME_TOLERANCE_S
from ego_sim.errors import UserError
from ego_sim.spec import (
    BANDS,
    BUILTIN_POLICIES,
    EpisodeSpec,
    LaneRules,
    State,
    choices,
    default_net,
    flag_or_name,
    input_type,
    optional,
    param,
    spec_fields,
)
from ego_sim.types import CONFIG_REGIONS, Band
from ego_sim.vtypes import VTYPE_FILE

_CONFIG_RE = re.compile(f"[TF]{{{len(CONFIG_REGIONS)}}}")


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
    if value is None and optional(name):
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
    if value is None and optional(name):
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
    if spec.kind == "scenarios" and spec.lane != 0:
        raise UserError(
            f"the library's scenarios start the ego in the right lane (lane 0), not lane {spec.lane}",
            where=where("lane"),
            hint="leave the lane out, or place a state in that lane (--state) instead",
        )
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
