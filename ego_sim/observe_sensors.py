"""The ego's own sensors and the paper's perception, at the sensors' rates.

Camera (rendered by MuJoCo, 5 % pixel noise) -> Canny, triangular ROI, Hough
-> lane borders (followed from frame to frame: ``lanes.LaneTracker``). Lidar
(ray-cast by MuJoCo, 0.1 m range noise) -> ground and self filtering,
K-means, Kalman tracks. Only the ego's odometry (its own speed and yaw rate)
is read from the vehicle; nothing about the other cars or the lane is.

For evaluation only, the observer also scores its tracks against the true
cars it is handed (velocity error of tracks at least ``VELOCITY_AGE_S`` old);
none of that feeds back into what it reports.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

from ego_sim import seeding, vtypes
from ego_sim.clock import TIME_TOLERANCE_S, Rate
from ego_sim.observe import Observation, to_ego_frame
from ego_sim.perception import lanes
from ego_sim.perception.occupancy import perceive_vehicles
from ego_sim.perception.tracking import Tracker
from ego_sim.sensors.camera import Camera
from ego_sim.sensors.lidar import Lidar
from ego_sim.types import CameraFrame, CameraSpec, EgoPose, LaneEstimate, LidarScan, LidarSpec, Track, VehicleState
from ego_sim.world import World

VELOCITY_AGE_S = 1.0
"""Tracks at least this old are scored for velocity error [s] (issue: after 1 s of tracking)."""

MATCH_RADIUS_M = 2.5
"""A track is scored against the true car whose centre is nearest, within this distance [m]."""


class SensorObserver:
    """Camera + lidar + perception on the ego car of ``world`` (an :class:`~ego_sim.observe.Observer`).

    Args:
        world: the MuJoCo world (the sensors render and ray-cast in it).
        camera_spec, lidar_spec: the sensors.
        seed: the episode's seed; camera noise, lidar noise and K-means draw from
            their own streams of it.
        car: the other cars' vehicle type: the lidar's car model has its footprint.
    """

    def __init__(
        self,
        world: World,
        camera_spec: CameraSpec,
        lidar_spec: LidarSpec,
        seed: int,
        car: vtypes.VehicleType | None = None,
    ) -> None:
        self.camera_spec = camera_spec
        self.lidar_spec = lidar_spec
        self.car = car or vtypes.car()
        self.camera = Camera(world, camera_spec, seeding.stream(seed, "camera"))
        self._lidar = Lidar(world, lidar_spec, seeding.stream(seed, "lidar"))
        self.restart(seed)

    def restart(self, seed: int) -> None:
        """Begin another episode on the same world (after ``World.reset``): the sensors draw from
        the new seed's streams, the tracks and the lane memory start empty, and the camera keeps
        its GL context (making one costs a worker about 10-20 ms an episode). Everything it then
        observes is what a new observer with this seed on a new world would observe."""
        self.seed = seed
        self.timings_s: dict[str, float] = {}
        self.last_frame: CameraFrame | None = None
        self.last_scan: LidarScan | None = None
        self.camera.reseed(seeding.stream(seed, "camera"))
        self._lidar.reseed(seeding.stream(seed, "lidar"))
        self._tracker = Tracker(1.0 / self.lidar_spec.rate_hz)
        self._camera_rate = Rate(self.camera_spec.rate_hz)
        self._lidar_rate = Rate(self.lidar_spec.rate_hz)
        self._lanes = lanes.LaneTracker(self.camera_spec)
        self._estimate = LaneEstimate(0.0, None, None)
        self._tracks: tuple[Track, ...] = ()
        self._vel_sq_sum = 0.0
        self._vel_n = 0

    def _tick(self, stage: str, t0: float) -> float:
        now = time.perf_counter()
        self.timings_s[stage] = self.timings_s.get(stage, 0.0) + now - t0
        return now

    def observe(self, time_s: float, pose: EgoPose, vehicles: Sequence[VehicleState]) -> Observation:
        camera_due, lidar_due = self._camera_rate.due(time_s), self._lidar_rate.due(time_s)
        t0 = time.perf_counter()
        if camera_due:
            self.last_frame = self.camera.capture(time_s)
            t0 = self._tick("render", t0)
            self._estimate = self._lanes.detect(self.last_frame.image, time_s)
            t0 = self._tick("lanes", t0)
        if lidar_due:
            self.last_scan = self._lidar.scan(time_s)
            t0 = self._tick("raycast", t0)
            tracks = perceive_vehicles(
                self.last_scan.points_m,
                self._tracker,
                time_s,
                self.seed,
                ego_speed_mps=pose.speed_mps,
                ego_yaw_rate_radps=pose.yaw_rate_radps,
                azimuth_step_deg=self.lidar_spec.azimuth_step_deg,
                car_length_m=self.car.length_m,
                car_width_m=self.car.width_m,
            )
            self._tracks = tuple(tracks)
            t0 = self._tick("tracking", t0)
            self._score(pose, vehicles)
        return Observation(self._estimate, self._tracks, camera_due, lidar_due)

    def _score(self, pose: EgoPose, vehicles: Sequence[VehicleState]) -> None:
        old = [t for t in self._tracks if t.age_s >= VELOCITY_AGE_S - TIME_TOLERANCE_S]
        if not old:
            return
        truth = to_ego_frame(pose, vehicles)
        for t in old:
            best = min(truth, key=lambda v: math.hypot(v.x_m - t.x_m, v.y_m - t.y_m), default=None)
            if best is None or math.hypot(best.x_m - t.x_m, best.y_m - t.y_m) > MATCH_RADIUS_M:
                continue
            self._vel_sq_sum += (t.vx_mps - best.vx_mps) ** 2 + (t.vy_mps - best.vy_mps) ** 2
            self._vel_n += 1

    def close(self) -> None:
        """Free the camera's GL context: MuJoCo renders garbage from a second context while one is open."""
        self.camera.close()

    def velocity_rmse_mps(self) -> float | None:
        """RMS velocity error of tracks at least 1 s old against the true cars [m/s]."""
        return math.sqrt(self._vel_sq_sum / self._vel_n) if self._vel_n else None
