"""Scenarios in which the traffic does something: a cut-in, a cut-out, a braking leader, ...

Each scenario kind (:class:`ScenarioKind`) is registered under its name in one
registry that refuses duplicates (:func:`register`); :func:`get` and
:func:`names` read it. A kind has numeric parameters, each with a range
(:class:`ScenarioParam`); an episode draws every parameter uniformly from its
range with the episode's ``"scenario"`` stream (a range given as one value is
that value), so one seed gives one scenario. :meth:`ScenarioKind.build` places
the cars; the returned :class:`Plan`'s :class:`Director` is called after every
SUMO step and sets the cars' speeds and lanes through the traffic bridge at the
scenario's moments (:class:`Commands` is the part of
:class:`~ego_sim.traffic.Traffic` it uses). The library's kinds are in
:mod:`ego_sim.scenarios.library`; the paper's 16 static scenes stay in
:mod:`ego_sim.scenario`.

Pure Python: the bridge is passed in, nothing here imports ``libsumo``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ego_sim.errors import UserError
from ego_sim.types import Band, EgoPose, RoadGeometry, VehicleState


class Commands(Protocol):
    """What a director may ask of the traffic bridge (:class:`~ego_sim.traffic.Traffic` has it)."""

    def command_speed(self, vid: str, speed_mps: float | None, *, checked: bool = True) -> None: ...

    def change_lane(self, vid: str, lane: int, *, hold_s: float = 1e6, avoid_collision: bool = False) -> None: ...

    def set_desired_speed(self, vid: str, speed_mps: float) -> None: ...


@dataclass(frozen=True, slots=True)
class ScenarioParam:
    """One parameter of a scenario kind: its default range [low, high] in ``unit``."""

    name: str
    low: float
    high: float
    unit: str
    help: str


@dataclass(frozen=True, slots=True)
class Car:
    """A car placed at the start: centre ``x_m`` [m] on ``lane``, cruising at ``speed_mps`` [m/s]; SUMO never
    changes its lane on its own (only the director does)."""

    id: str
    lane: int
    x_m: float
    speed_mps: float


class Director:
    """Sets the cars' speeds and lanes at the scenario's moments; :meth:`update` is called after every SUMO step.

    ``event_s`` is when the scenario's event began (None until it does); ``event`` names it.
    """

    event: str = ""

    def __init__(self) -> None:
        self.event_s: float | None = None
        self._brakes: dict[str, tuple[float, float, float, float]] = {}  # id -> (t0, v0, decel, v_end)

    def update(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState], traffic: Commands) -> None:
        """Look at the scene after the step that ended at ``t_s`` [s]; command what the scenario does now."""
        if self.event_s is None and self.trigger(t_s, ego, cars):
            self.event_s = t_s
            self.act(t_s, ego, cars, traffic)
        self._brake(t_s, traffic)

    def trigger(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState]) -> bool:
        """Whether the event happens now."""
        raise NotImplementedError

    def act(self, t_s: float, ego: EgoPose, cars: Mapping[str, VehicleState], traffic: Commands) -> None:
        """What happens at the event."""
        raise NotImplementedError

    def brake(self, vid: str, t_s: float, v0_mps: float, decel_mps2: float, v_end_mps: float) -> None:
        """From ``t_s`` on, car ``vid`` slows from ``v0_mps`` at ``decel_mps2`` [m/s^2] down to ``v_end_mps``."""
        self._brakes[vid] = (t_s, v0_mps, decel_mps2, min(v_end_mps, v0_mps))

    def _brake(self, t_s: float, traffic: Commands) -> None:
        for vid, (t0, v0, decel, v_end) in self._brakes.items():
            # Unchecked: SUMO would cap the deceleration at the type's decel (4.5 m/s^2); nothing is ahead of it.
            # The speed set now is driven in the next step, which ends one step later.
            traffic.command_speed(vid, max(v_end, v0 - decel * (t_s - t0)), checked=False)


@dataclass(frozen=True, slots=True)
class Plan:
    """A built scenario: the ego's start, the cars, and who directs them."""

    ego_start: EgoPose
    cars: tuple[Car, ...]
    director: Director
    values: Mapping[str, float] = field(default_factory=dict)


Builder = Callable[
    [Mapping[str, float], Band, RoadGeometry, EgoPose, np.random.Generator], tuple[tuple[Car, ...], Director]
]


@dataclass(frozen=True, slots=True)
class ScenarioKind:
    """A named scenario: its parameters and the function that places its cars and makes its director."""

    name: str
    help: str
    params: tuple[ScenarioParam, ...]
    builder: Builder

    def param(self, name: str) -> ScenarioParam | None:
        return next((p for p in self.params if p.name == name), None)

    def draw(self, ranges: Mapping[str, tuple[float, float]], rng: np.random.Generator) -> dict[str, float]:
        """Every parameter's value: uniform in its range (``ranges`` overrides the defaults), one draw each
        in declaration order whatever is overridden, so an override changes nothing else."""
        out = {}
        for p in self.params:
            low, high = ranges.get(p.name, (p.low, p.high))
            u = float(rng.uniform())
            out[p.name] = low + (high - low) * u
        return out

    def build(
        self,
        ranges: Mapping[str, tuple[float, float]],
        band: Band,
        road: RoadGeometry,
        ego_start: EgoPose,
        rng: np.random.Generator,
    ) -> Plan:
        values = self.draw(ranges, rng)
        cars, director = self.builder(values, band, road, ego_start, rng)
        return Plan(ego_start, cars, director, values)


_REGISTRY: dict[str, ScenarioKind] = {}


def register(name: str, help: str, params: Sequence[ScenarioParam]) -> Callable[[Builder], Builder]:
    """Register a scenario kind under ``name``; a name registered twice is refused (ValueError)."""

    def wrap(builder: Builder) -> Builder:
        if name in _REGISTRY:
            raise ValueError(f"scenario kind {name!r} is already registered")
        names = [p.name for p in params]
        if len(set(names)) != len(names):
            raise ValueError(f"scenario kind {name!r} names a parameter twice")
        _REGISTRY[name] = ScenarioKind(name, help, tuple(params), builder)
        return builder

    return wrap


@functools.cache
def _load() -> None:
    from ego_sim.scenarios import library  # noqa: F401  (registers the library's kinds)


def names() -> tuple[str, ...]:
    """Every registered scenario kind, in registration order."""
    _load()
    return tuple(_REGISTRY)


def get(name: str, where: str = "--scenario") -> ScenarioKind:
    """The scenario kind ``name``; a one-line UserError for an unknown one."""
    _load()
    if name not in _REGISTRY:
        raise UserError(f"unknown scenario {name!r}", where=where, hint=f"use one of: {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def ranges_for(name: str, params: Sequence[tuple[str, float, float]]) -> dict[str, tuple[float, float]]:
    """The ranges of scenario ``name`` among an episode's ``params`` ((key, low, high); a key is
    ``param`` or ``scenario.param``; a qualified key is for its scenario only)."""
    out = {}
    for key, low, high in params:
        scenario, _, pname = key.rpartition(".")
        if scenario in ("", name):
            out[pname] = (low, high)
    return out


def check_params(params: Sequence[tuple[str, float, float]], scenario: str | None, where: str) -> None:
    """Refuse a parameter no scenario of these has (a qualified key: its scenario must have it)."""
    for key, _, _ in params:
        owner, _, pname = key.rpartition(".")
        kind_name = owner or scenario
        if kind_name is None:
            raise UserError(f"parameter {key!r} needs a scenario", where=where, hint="give --scenario NAME")
        kind = get(kind_name, where)
        if kind.param(pname) is None:
            known = ", ".join(p.name for p in kind.params)
            raise UserError(f"scenario {kind_name!r} has no parameter {pname!r}", where=where, hint=f"use {known}")
