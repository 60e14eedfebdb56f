"""SUMO's surrogate safety measures (its SSM device) for the ego twin: the options that equip it and its output.

Pure Python (no ``libsumo``): :func:`sumo_options` is what :class:`~ego_sim.traffic.sim.Traffic`
passes to SUMO, :func:`read_conflicts` and :func:`summarize` read the file SUMO wrote.

Facts about SUMO's SSM device (SUMO 1.28, ``MSDevice_SSM``) this relies on:

* ``--device.ssm.explicit ID,...`` equips the named vehicles (when they are
  built).
* Every equipped vehicle tracks an *encounter* with each vehicle within
  ``--device.ssm.range`` (default 50 m) and writes it as a
  ``<conflict begin= end= ego= foe=>`` element when one of its measures passed
  its threshold; ``end`` runs ``--device.ssm.extratime`` (default 5 s) past
  the last conflicting step. Inside: ``<minTTC value=...>`` [s],
  ``<maxDRAC value=...>`` [m/s^2], ``<PET value=...>`` [s], each ``NA`` when
  the measure never applied in that encounter.
* The thresholds that make an encounter a conflict: TTC below 3 s, DRAC
  above 3 m/s^2, PET below 2 s (SUMO's defaults, ``DEFAULT_THRESHOLD_*``;
  the values reported are the encounter's extremes, also those on the other
  side of their own threshold when another measure made it a conflict).
* TTC is the bumper-to-bumper gap over the closing speed for a follower
  faster than its leader (on the same lane or lanes that lead into each
  other), also when the foe is the follower; a collision is reported with
  TTC 0 (type 111). DRAC is the follower's deceleration that avoids the crash,
  (closing speed)^2 / (2 gap). PET needs a crossing or merging zone from a
  junction's foe matrix: on this one-edge road it is ``NA`` unless a
  vehicle's path crosses a junction, so ``min_pet_s`` is mostly None.
* The device writes an encounter when it ends, when its vehicle leaves the
  simulation, or when SUMO closes: the file is complete only after
  ``libsumo.close()``.
* With SUMO's standard lane model a vehicle is on one lane only, so the
  twin's device sees only the cars on the lane under its front bumper: during
  a lane change it misses the other lane (the car ahead in the lane the ego
  leaves, the car behind in the lane it enters until its front crosses).
  :func:`ego_sim.safety.footprint_ttc` is the measure over both lanes.
  Equipping the shadow (:mod:`~ego_sim.traffic.twin`) as well is no remedy:
  it is lane-centred, so it closes in on the car ahead in the lane the ego is
  leaving even when the ego's footprint overlaps that lane by a centimetre
  and clears the car by a metre (tried: a clean FTFT overtake then had a
  0.81 s "conflict"). Only the twin is equipped, and the shadow is no foe
  (its encounters with the twin are dropped).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ego_sim.errors import EpisodeError
from ego_sim.traffic.conventions import EGO_ID, SHADOW_ID
from ego_sim.types import SsmSummary

SSM_FILE = "ssm.xml"
"""SUMO's SSM output, in a run's output directory."""

MEASURES = ("TTC", "DRAC", "PET")
THRESHOLDS = (3.0, 3.0, 2.0)
"""SUMO's default thresholds, in the order of :data:`MEASURES`: TTC < 3 s, DRAC > 3 m/s^2, PET < 2 s."""


@dataclass(frozen=True, slots=True)
class SsmConflict:
    """One ``<conflict>`` element of SUMO's SSM output.

    Attributes:
        ego: the equipped vehicle (``"ego"``).
        foe: the other vehicle.
        begin_s, end_s: SUMO's encounter times [s].
        min_ttc_s: the encounter's smallest time to collision [s] (None: SUMO wrote NA).
        max_drac_mps2: its largest deceleration rate to avoid a crash [m/s^2] (None: NA).
        min_pet_s: its post-encroachment time [s] (None: NA).
    """

    ego: str
    foe: str
    begin_s: float
    end_s: float
    min_ttc_s: float | None
    max_drac_mps2: float | None
    min_pet_s: float | None


def sumo_options(path: Path) -> list[str]:
    """SUMO's options that equip the twin with an SSM device writing to ``path``."""
    return [
        "--device.ssm.explicit", EGO_ID,
        "--device.ssm.measures", " ".join(MEASURES),
        "--device.ssm.thresholds", " ".join(repr(t) for t in THRESHOLDS),
        "--device.ssm.file", str(path),
    ]  # fmt: skip


def _value(conflict: ET.Element, tag: str) -> float | None:
    element = conflict.find(tag)
    if element is None:
        return None
    text = element.get("value", "NA")
    return None if text == "NA" else float(text)


def read_conflicts(path: Path) -> list[SsmConflict]:
    """The ego twin's conflicts in SUMO's SSM output at ``path`` (none with its shadow).

    Raises:
        EpisodeError: the file is missing or not SUMO's SSM output.
    """
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise EpisodeError(f"cannot read SUMO's SSM output {path}: {exc}") from exc
    out = []
    for c in root.iter("conflict"):
        ego, foe = c.get("ego", ""), c.get("foe", "")
        if ego != EGO_ID or foe == SHADOW_ID:
            continue
        conflict = SsmConflict(
            ego=ego, foe=foe, begin_s=float(c.get("begin", "nan")), end_s=float(c.get("end", "nan")),
            min_ttc_s=_value(c, "minTTC"), max_drac_mps2=_value(c, "maxDRAC"), min_pet_s=_value(c, "PET"),
        )  # fmt: skip
        out.append(conflict)
    return out


def _extreme(values: Iterable[float | None], pick: Callable[[list[float]], float]) -> float | None:
    present = [v for v in values if v is not None]
    return pick(present) if present else None


def summarize(conflicts: Sequence[SsmConflict]) -> SsmSummary:
    """The episode's SSM figures: extremes over every conflict, and the number of conflicts."""
    return SsmSummary(
        min_ttc_s=_extreme((c.min_ttc_s for c in conflicts), min),
        max_drac_mps2=_extreme((c.max_drac_mps2 for c in conflicts), max),
        min_pet_s=_extreme((c.min_pet_s for c in conflicts), min),
        conflicts=len(conflicts),
    )
