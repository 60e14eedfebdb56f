"""What the ego car knows: ground truth, or its own sensors and perception.

An observer turns the world at one instant into what the driver needs: the
lane estimate for steering (:class:`~ego_sim.types.LaneEstimate`) and the
:class:`~ego_sim.types.Surroundings` (tracks, occupancy, believed lane).
Both kinds run at the sensors' rates (camera for lanes, lidar for cars) and
hold their last output in between, so the two modes differ only in where the
numbers come from.

* :class:`GroundTruthObserver` projects the true lane borders through the
  ideal camera model and reads the other cars' true poses.
* ``SensorObserver`` (``ego_sim.observe_sensors``) renders the camera,
  ray-casts the lidar and runs the paper's perception.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from ego_sim.clock import Rate
from ego_sim.geometry.camera import Pinhole, pinhole
from ego_sim.regions import RegionGeometry, occupancy
from ego_sim.types import (
    CameraFrame,
    CameraSpec,
    EgoPose,
    LaneEstimate,
    RoadGeometry,
    Surroundings,
    Track,
    VehicleState,
)

if TYPE_CHECKING:
    from ego_sim.sensors.camera import Camera


@dataclass(frozen=True, slots=True)
class Observation:
    """What the sensors' perception reports at one step.

    ``lanes_new`` / ``cars_new`` say whether the lane lines or the tracks were
    refreshed at this step (a sensor fired); otherwise they are the last ones held.
    """

    lane_estimate: LaneEstimate
    tracks: tuple[Track, ...]
    lanes_new: bool
    cars_new: bool


class Observer(Protocol):
    """What the step loop asks of the ego's source of knowledge (ground truth or its sensors)."""

    @property
    def camera(self) -> Camera | None:
        """The camera it renders with (the video shows its frames), or None: it renders nothing."""

    @property
    def last_frame(self) -> CameraFrame | None:
        """The camera frame the lane estimate came from, or None."""

    @property
    def timings_s(self) -> Mapping[str, float]:
        """Wall time per perception stage so far [s] (``EpisodeResult.timings_s`` as ``perception.<stage>``)."""

    def observe(self, time_s: float, pose: EgoPose, vehicles: Sequence[VehicleState]) -> Observation:
        """Sense and perceive at ``time_s`` [s] what is due; hold the rest."""

    def velocity_rmse_mps(self) -> float | None:
        """RMS velocity error of its tracks against the true cars [m/s], or None (ground truth)."""

    def close(self) -> None:
        """Free what it holds (a camera's GL context)."""


def surroundings(
    tracks: Sequence[Track],
    *,
    lane: int,
    offset_in_lane_m: float,
    ego_speed_mps: float,
    road: RoadGeometry,
    geometry: RegionGeometry,
    heading_rad: float = 0.0,
) -> Surroundings:
    """The driver's view: tracks plus the occupancy of the regions around the believed lane.

    ``heading_rad``: the ego's believed heading relative to the road, positive left [rad]; the regions are
    laid out in the ego frame, the driver's speed law and checks turn the tracks into the road's.
    """
    lane = min(max(lane, 0), road.n_lanes - 1)
    # Regions are laid out around the ego's lane, not its exact lateral position.
    xy = [(float(t.x_m), float(t.y_m + offset_in_lane_m)) for t in tracks]
    occ = occupancy(
        xy,
        road.lane_width_m,
        geometry,
        left_lane_exists=lane < road.n_lanes - 1,
        right_lane_exists=lane > 0,
    )
    return Surroundings(
        occupancy=occ,
        tracks=tuple(tracks),
        ego_speed_mps=ego_speed_mps,
        lane=lane,
        offset_in_lane_m=offset_in_lane_m,
        lane_width_m=road.lane_width_m,
        heading_rad=heading_rad,
    )


def to_ego_frame(pose: EgoPose, vehicles: Sequence[VehicleState]) -> list[Track]:
    """The other cars as exact tracks in the ego frame.

    Position: the car's centre in ego axes [m]. Velocity: its velocity over the
    ground expressed in ego axes, minus the ego's own forward speed (the
    convention of :class:`~ego_sim.types.Track` and of the lidar tracker); the
    rotation of the ego frame itself does not enter it.
    """
    c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
    ids = _TRACK_IDS
    out = []
    for v in vehicles:
        track_id = ids.get(v.id)
        if track_id is None:
            if len(ids) >= _TRACK_IDS_KEPT:
                ids.clear()
            track_id = ids[v.id] = zlib.crc32(v.id.encode())
        dx, dy = v.x_m - pose.x_m, v.y_m - pose.y_m
        gx, gy = v.speed_mps * math.cos(v.heading_rad), v.speed_mps * math.sin(v.heading_rad)
        # Track(id, x_m, y_m, vx_mps, vy_mps, age_s)
        out.append(
            Track(track_id, c * dx + s * dy, -s * dx + c * dy, c * gx + s * gy - pose.speed_mps, -s * gx + c * gy, 0.0)
        )
    return out


_TRACK_IDS: dict[str, int] = {}
"""SUMO id -> the exact track's id (its CRC-32), worked out once per car rather than at every frame."""
_TRACK_IDS_KEPT = 4096


def true_lane_estimate(pose: EgoPose, road: RoadGeometry, spec: CameraSpec | Pinhole, time_s: float) -> LaneEstimate:
    """The borders of the ego's current lane as the ideal camera would see them (``spec``: the camera, or
    its :class:`~ego_sim.geometry.camera.Pinhole`)."""
    lane = road.lane_of(pose.y_m)
    if lane < 0:
        return LaneEstimate(time_s, None, None)
    right_y, left_y = road.lane_borders_y_m(lane)
    h = pose.heading_rad
    cos_h = math.cos(h)
    image_line = (spec if isinstance(spec, Pinhole) else pinhole(spec)).image_line
    return LaneEstimate(time_s, image_line((left_y - pose.y_m) / cos_h, h), image_line((right_y - pose.y_m) / cos_h, h))


def true_surroundings(
    pose: EgoPose,
    vehicles: Sequence[VehicleState],
    road: RoadGeometry,
    geometry: RegionGeometry,
    tracks: Sequence[Track] | None = None,
) -> Surroundings:
    """Ground truth: the true lane, offset and cars (for validation and the trace). ``tracks``: the cars'
    exact tracks, ``to_ego_frame(pose, vehicles)``, when the caller has them already."""
    lane = max(road.lane_of(pose.y_m), 0)
    return surroundings(
        to_ego_frame(pose, vehicles) if tracks is None else tracks,
        lane=lane,
        offset_in_lane_m=pose.y_m - road.lane_center_y_m[lane],
        ego_speed_mps=pose.speed_mps,
        road=road,
        geometry=geometry,
    )


@dataclass(slots=True)
class GroundTruthObserver:
    """Perfect perception at the sensors' rates (an :class:`Observer`).

    Args:
        road, camera_spec: the road and the (ideal) camera whose lane lines are computed.
        lane_rate_hz, cars_rate_hz: how often lanes and cars are refreshed [Hz].
    """

    road: RoadGeometry
    camera_spec: CameraSpec
    lane_rate_hz: float = 10.0
    cars_rate_hz: float = 10.0
    camera: None = field(default=None, init=False)  # it renders nothing
    last_frame: None = field(default=None, init=False)
    timings_s: Mapping[str, float] = field(default_factory=dict, init=False)
    _lanes: Rate = field(init=False)
    _cars: Rate = field(init=False)
    _estimate: LaneEstimate = field(default_factory=lambda: LaneEstimate(0.0, None, None))
    _tracks: tuple[Track, ...] = ()
    _camera: Pinhole = field(init=False)
    _held: Observation | None = None  # what a step at which nothing is due sees (made once per refresh)

    def __post_init__(self) -> None:
        self._lanes, self._cars = Rate(self.lane_rate_hz), Rate(self.cars_rate_hz)
        self._camera = pinhole(self.camera_spec)

    def observe(self, time_s: float, pose: EgoPose, vehicles: Sequence[VehicleState]) -> Observation:
        lanes_due, cars_due = self._lanes.due(time_s), self._cars.due(time_s)  # both due at 0 s
        if not (lanes_due or cars_due):
            if self._held is None:
                self._held = Observation(self._estimate, self._tracks, False, False)
            return self._held
        self._held = None
        if lanes_due:
            self._estimate = true_lane_estimate(pose, self.road, self._camera, time_s)
        if cars_due:
            self._tracks = tuple(to_ego_frame(pose, vehicles))
        return Observation(self._estimate, self._tracks, lanes_due, cars_due)

    def velocity_rmse_mps(self) -> None:
        return None

    def close(self) -> None:
        pass
