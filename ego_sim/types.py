"""Small frozen records that cross module borders.

Conventions used everywhere in ego_sim:

* World frame = SUMO's network frame: x east, y north, metres. The road runs
  along +x. Headings are mathematical: 0 rad along +x, counter-clockwise
  positive. (SUMO's own angle is degrees, 0 = north, clockwise; only
  ``ego_sim.traffic`` converts.)
* Lane index 0 is the rightmost lane, as in SUMO.
* Ego frame: origin at the centre of the ego car's footprint on the road
  surface, x forward, y left, z up.
* Vehicle positions are the centre of the vehicle's bounding box. (SUMO
  reports the front-bumper centre; only ``ego_sim.traffic`` converts.)

Nothing here imports a simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

CONFIG_REGIONS: tuple[str, ...] = ("N", "NW", "SW", "W")
"""The paper's four regions in the column order of its Table 1. A scenario code such as ``FTFT``
has one letter per region in this order (T = free, F = occupied); the rules file's fluents are
``free_<region>``. Every other place reads the order from here."""

CrashKind = Literal["rear", "rear_struck", "side"]
"""How the ego's first crash happened (``ego_sim.record.classify_crash``): ``rear``, its front ran
into a car ahead; ``rear_struck``, a car ran into its back; ``side``, a lateral contact."""


@dataclass(frozen=True, slots=True)
class Band:
    """A speed band: how fast the other cars drive and how fast the ego cruises among them.

    Attributes:
        name: what campaign specs, the CLI and the CSV call it (``slow``, ``fast``, ...).
        speed_mps: (low, high): each other car's desired speed is uniform in [low, high] [m/s].
        ego_cruise_mps: the ego's steady-motion and overtaking speed [m/s].
    """

    name: str
    speed_mps: tuple[float, float]
    ego_cruise_mps: float


@dataclass(frozen=True, slots=True)
class RoadGeometry:
    """A straight road along +x, read from the SUMO net.

    Attributes:
        edge_id: the SUMO edge the road is.
        x_start_m: x of the edge's start [m].
        x_end_m: x of the edge's end [m].
        lane_center_y_m: y of each lane's centre line [m], index 0 = rightmost.
        lane_width_m: width of one lane [m].
    """

    edge_id: str
    x_start_m: float
    x_end_m: float
    lane_center_y_m: tuple[float, ...]
    lane_width_m: float

    @property
    def length_m(self) -> float:
        return self.x_end_m - self.x_start_m

    @property
    def n_lanes(self) -> int:
        return len(self.lane_center_y_m)

    @property
    def right_edge_y_m(self) -> float:
        """y of the road's right border (the right side of lane 0) [m]."""
        return self.lane_center_y_m[0] - self.lane_width_m / 2

    @property
    def left_edge_y_m(self) -> float:
        """y of the road's left border (the left side of the last lane) [m]."""
        return self.lane_center_y_m[-1] + self.lane_width_m / 2

    @property
    def center_y_m(self) -> float:
        return (self.right_edge_y_m + self.left_edge_y_m) / 2

    def lane_of(self, y_m: float) -> int:
        """The lane index whose strip contains ``y_m``, or -1 off the road."""
        centres, width = self.lane_center_y_m, self.lane_width_m  # (right_edge_y_m and n_lanes, inlined: per step)
        k = math.floor((y_m - (centres[0] - width / 2)) / width)
        return k if 0 <= k < len(centres) else -1

    def lane_borders_y_m(self, lane: int) -> tuple[float, float]:
        """(right border y, left border y) of ``lane`` [m]."""
        c = self.lane_center_y_m[lane]
        return c - self.lane_width_m / 2, c + self.lane_width_m / 2


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One SUMO vehicle at one instant, in the world frame.

    Attributes:
        id: SUMO vehicle id.
        x_m, y_m: centre of the vehicle's bounding box [m].
        heading_rad: heading, 0 along +x, counter-clockwise positive [rad].
        speed_mps: speed along the heading [m/s].
        length_m, width_m: bounding box [m].
        lane: lane index (0 = rightmost), -1 when SUMO puts it on no lane of the road.
    """

    id: str
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    length_m: float
    width_m: float
    lane: int


@dataclass(frozen=True, slots=True)
class EgoPose:
    """The ego car's chassis in the world frame.

    Attributes:
        x_m, y_m: centre of the chassis footprint [m].
        heading_rad: yaw, 0 along +x, counter-clockwise positive [rad].
        speed_mps: forward speed (velocity projected on the heading) [m/s].
        yaw_rate_radps: yaw rate [rad/s].
        length_m, width_m: chassis bounding box [m].
    """

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    yaw_rate_radps: float
    length_m: float
    width_m: float


@dataclass(frozen=True, slots=True)
class Controls:
    """The paper's control inputs (eqs. 4-8): linear speed v and steering angle delta.

    Attributes:
        speed_mps: commanded forward speed [m/s], >= 0.
        steer_rad: commanded front-wheel steering angle, positive = left [rad].
    """

    speed_mps: float
    steer_rad: float


@dataclass(frozen=True, slots=True)
class Contact:
    """A MuJoCo contact between the ego car and another car.

    Attributes:
        other_id: SUMO id of the other car.
        x_m, y_m: contact point in the world frame [m].
        depth_m: penetration depth, positive when the geoms overlap [m].
    """

    other_id: str
    x_m: float
    y_m: float
    depth_m: float


@dataclass(frozen=True, slots=True)
class SumoCollision:
    """A collision SUMO reports between two of its vehicles (or one and the ego twin)."""

    time_s: float
    collider: str
    victim: str
    kind: str


@dataclass(frozen=True, slots=True)
class SsmSummary:
    """SUMO's surrogate safety measures of the ego over one run (:mod:`ego_sim.traffic.ssm`).

    Attributes:
        min_ttc_s: smallest time to collision over the ego's SSM conflicts [s]; None: no conflict had one.
        max_drac_mps2: largest deceleration rate to avoid a crash [m/s^2]; None: none.
        min_pet_s: smallest post-encroachment time [s]; None: none (on a straight road PET rarely applies).
        conflicts: the number of SSM conflicts (encounters past one of SUMO's thresholds).
    """

    min_ttc_s: float | None = None
    max_drac_mps2: float | None = None
    min_pet_s: float | None = None
    conflicts: int = 0


@dataclass(frozen=True, slots=True)
class CameraSpec:
    """Pinhole RGB camera on the ego car.

    Attributes:
        width_px, height_px: image size [px].
        fovy_deg: vertical field of view [deg].
        x_m: mount point ahead of the ego centre [m].
        z_m: mount height above the road [m].
        pitch_down_rad: downward tilt of the optical axis [rad].
        rate_hz: frame rate [Hz].
        noise_std_frac: Gaussian pixel noise std as a fraction of 255 (paper: 0.05).
    """

    width_px: int = 320
    height_px: int = 240
    fovy_deg: float = 60.0
    x_m: float = 0.5
    z_m: float = 1.4
    pitch_down_rad: float = 0.20
    rate_hz: float = 10.0
    noise_std_frac: float = 0.05


@dataclass(frozen=True, slots=True)
class LidarSpec:
    """Roof-mounted spinning 3D lidar.

    Attributes:
        channels: vertical channels.
        elevation_min_deg, elevation_max_deg: elevation of the lowest / highest channel [deg].
        azimuth_step_deg: horizontal resolution [deg] over 360 deg.
        max_range_m: maximum range [m]; rays with no hit are dropped.
        z_m: mount height above the road [m].
        rate_hz: scan rate [Hz].
        noise_std_m: Gaussian range noise std [m] (paper: 0.1).
    """

    channels: int = 16
    elevation_min_deg: float = -15.0
    elevation_max_deg: float = 15.0
    azimuth_step_deg: float = 1.0
    max_range_m: float = 60.0
    z_m: float = 1.9
    rate_hz: float = 10.0
    noise_std_m: float = 0.1


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """An RGB frame: ``image`` is (height, width, 3) uint8, taken at ``time_s`` [s]."""

    time_s: float
    image: npt.NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class LidarScan:
    """A point cloud in the ego frame: ``points_m`` is (n, 3) float64 [m], taken at ``time_s`` [s]."""

    time_s: float
    points_m: FloatArray


@dataclass(frozen=True, slots=True)
class LaneEstimate:
    """Lane borders seen by the camera, in image normal form (rho [px], theta [rad]).

    ``left`` / ``right`` are None when that border was not found in the frame.
    """

    time_s: float
    left: tuple[float, float] | None
    right: tuple[float, float] | None


@dataclass(frozen=True, slots=True)
class Track:
    """A tracked car, in the ego frame.

    Attributes:
        id: track id, unique within an episode.
        x_m, y_m: estimated centre [m] (ego frame).
        vx_mps, vy_mps: estimated velocity relative to the ego, in ego axes [m/s].
        age_s: time since the track was born [s].
    """

    id: int
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    age_s: float


@dataclass(frozen=True, slots=True)
class Occupancy:
    """Which regions around the ego car are free (True) or occupied (False).

    N, NW, W, SW are the paper's (Fig. 2). NE, E, SE mirror them on the right
    of the ego's lane; the overtaking manoeuvre uses E and SE to know when the
    right lane is clear behind it.
    """

    free_N: bool = True
    free_NW: bool = True
    free_W: bool = True
    free_SW: bool = True
    free_NE: bool = True
    free_E: bool = True
    free_SE: bool = True

    @classmethod
    def from_config(cls, config: str) -> Occupancy:
        """The occupancy a scenario code describes (one letter per :data:`CONFIG_REGIONS`; the right side free)."""
        return cls(**{f"free_{r}": c == "T" for r, c in zip(CONFIG_REGIONS, config, strict=True)})

    def fluents(self) -> dict[str, bool]:
        """The MDP state: the four fluents of the paper's program, ``free_<region>``."""
        return {f"free_{r}": getattr(self, f"free_{r}") for r in CONFIG_REGIONS}

    def config(self) -> str:
        """The paper's four-letter code (:data:`CONFIG_REGIONS` order, T = free)."""
        return "".join("T" if getattr(self, f"free_{r}") else "F" for r in CONFIG_REGIONS)


@dataclass(frozen=True, slots=True)
class Surroundings:
    """What perception tells the driver at one instant.

    Attributes:
        occupancy: the regions around the ego (from the same tracks).
        tracks: perceived cars in the ego frame.
        ego_speed_mps: the ego's own speed (odometry) [m/s].
        lane: the lane the ego believes it is in (0 = right).
        offset_in_lane_m: the ego's lateral offset from that lane's centre, positive left [m].
        lane_width_m: [m].
        heading_rad: the ego's heading relative to the road, positive left [rad] (the lane keeper's
            estimate from the camera); the tracks' frame is turned by it against the road's.
    """

    occupancy: Occupancy
    tracks: Sequence[Track]
    ego_speed_mps: float
    lane: int
    offset_in_lane_m: float
    lane_width_m: float
    heading_rad: float = 0.0
