"""The vehicle types of the road (``sumo_net/vtypes.add.xml``): the one source of every car's size.

SUMO drives the other cars as type ``car`` and the ego's twin as type ``ego``
(the twin has the MuJoCo chassis' footprint). Everything else that needs a
car's length or width (the scenario's start poses, the behaviors' gaps, the
lidar's car model, the MuJoCo chassis, the video) reads it here. The file is
read with the standard library when first asked for, once per process.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from ego_sim import paths
from ego_sim.errors import UserError

VTYPE_FILE = "vtypes.add.xml"
"""The additional file beside a net that holds its vehicle types (SUMO loads it with the net)."""

CAR = "car"
EGO = "ego"


@dataclass(frozen=True, slots=True)
class VehicleType:
    """One ``<vType>``: its id, bounding box [m] and the gap it keeps to a standing leader [m]."""

    id: str
    length_m: float
    width_m: float
    height_m: float
    min_gap_m: float = 2.5  # SUMO's default minGap for a passenger car

    @property
    def jam_density_veh_per_km(self) -> float:
        """Cars of this type per km of one lane, standing ``min_gap_m`` apart [veh/km]."""
        return 1000.0 / (self.length_m + self.min_gap_m)


@functools.cache
def read_vtypes(path: Path) -> dict[str, VehicleType]:
    """Every ``<vType>`` of an additional file, by id.

    Raises:
        UserError: the file is missing or not XML, or a type's size is missing or not a positive number.
    """
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise UserError(
            "vehicle type file not found", where=path, hint=f"put the net's {VTYPE_FILE} beside it"
        ) from None
    except (OSError, ET.ParseError) as exc:
        raise UserError(f"cannot read vehicle types: {exc}", where=path) from None
    out: dict[str, VehicleType] = {}
    for element in root.iter("vType"):
        vid = element.get("id", "")
        sizes = []
        for attribute in ("length", "width", "height"):
            text = element.get(attribute)
            try:
                value = float(text) if text is not None else math.nan
            except ValueError:
                value = math.nan
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"vType {vid!r} needs a positive {attribute} [m], got {text!r}", where=path)
            sizes.append(value)
        try:
            min_gap_m = float(element.get("minGap", "2.5"))
        except ValueError:
            min_gap_m = math.nan
        if not (math.isfinite(min_gap_m) and min_gap_m >= 0):
            raise UserError(f"vType {vid!r} needs a minGap >= 0 [m], got {element.get('minGap')!r}", where=path)
        length_m, width_m, height_m = sizes
        out[vid] = VehicleType(vid, length_m, width_m, height_m, min_gap_m)
    return out


def vehicle_type(vtype_id: str, net_dir: Path | None = None) -> VehicleType:
    """The type ``vtype_id`` (``"car"`` or ``"ego"``) of the net in ``net_dir`` (default ``sumo_net/``)."""
    path = Path(paths.SUMO_NET_DIR if net_dir is None else net_dir) / VTYPE_FILE
    types = read_vtypes(path)
    if vtype_id not in types:
        raise UserError(f"no vType {vtype_id!r}", where=path, hint=f"the simulator needs types {CAR!r} and {EGO!r}")
    return types[vtype_id]


def car(net_dir: Path | None = None) -> VehicleType:
    """The other cars' type."""
    return vehicle_type(CAR, net_dir)


def ego(net_dir: Path | None = None) -> VehicleType:
    """The ego twin's type (the MuJoCo chassis' footprint)."""
    return vehicle_type(EGO, net_dir)
