"""Messages that travel between blocks on abstract ports: what sensors publish and perception
reads (``LidarScan``, XYZIRT), and what perception hands to the controller (``ObstacleList``).

Below the sensors and perception, so that both import it and neither imports the other. Oracle
perception and the sensor pipelines all publish ``ObstacleList`` on a port named ``obstacles``,
so the controller never knows which produced it."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud


@dc.dataclass(frozen=True)
class Obstacle:
    id: int  # stable identity (a track id, or the body index for the oracle)
    name: str  # what it is, when known ("rc_car", "far_wall"); "" otherwise
    source: str  # "lidar", "camera", "stereo", ...
    stamp: float  # capture time of the measurement (s, simulation clock)
    p_W: tuple[float, float]  # footprint centre in the world frame
    yaw: float  # footprint orientation (rad)
    half_extents: tuple[float, float]  # footprint half length / half width (m)
    v_W: tuple[float, float] = (0.0, 0.0)  # ground velocity (m/s)
    static: bool = False  # part of the fixed structure (walls)
    velocity_known: bool = True  # False for a new detection whose velocity is not estimated yet
    z_range: tuple[float, float] = (0.0, math.inf)  # bottom and top above the ground (m)
    position_sigma: float = 0.0  # 1-sigma position uncertainty at the capture time (m)
    velocity_sigma: float = 0.0  # 1-sigma velocity uncertainty (m/s), per axis, worst axis

    def predicted_center(self, t: float) -> np.ndarray:
        """Footprint centre at simulation time t, constant velocity from the capture time."""
        dt = t - self.stamp
        return np.array([self.p_W[0] + self.v_W[0] * dt, self.p_W[1] + self.v_W[1] * dt])

    @property
    def radius(self) -> float:
        return math.hypot(*self.half_extents)

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's Value copies need not copy it


@dc.dataclass(frozen=True)
class ObstacleList:
    obstacles: tuple[Obstacle, ...] = ()
    # Capture time of the data the list describes (the camera frame it came from), so that an
    # empty list also says how old it is; None: not known (the newest obstacle's stamp then).
    stamp: float | None = None

    def __len__(self) -> int:
        return len(self.obstacles)

    def __iter__(self):
        return iter(self.obstacles)

    def __deepcopy__(self, memo):
        return self  # immutable


# Stereo points merged into a lidar scan carry ring = STEREO_RING_OFFSET + their 16-pixel row band
# (lidar_stereo_fusion), so that one detector serves both and can tell them apart.
STEREO_RING_OFFSET = 1000


@dc.dataclass(frozen=True)
class LidarScan:
    """One revolution (frame) of points in XYZIRT layout plus range, in the sensor frame."""

    sensor: str
    stamp: float  # scan start time (simulation clock, s)
    xyz: np.ndarray  # (N, 3) float32, sensor frame at each point's firing time
    intensity: np.ndarray  # (N,) float32, rho cos(theta) / R^2
    ring: np.ndarray  # (N,) uint16
    time: np.ndarray  # (N,) float32, s since stamp
    range: np.ndarray  # (N,) float32, measured range (m)
    slice_times: np.ndarray = dc.field(default_factory=lambda: np.zeros(0))  # (S,) absolute
    slice_poses: tuple = ()  # (S,) true X_WS at the slice times (RigidTransform)
    period_s: float = 0.1
    truth_range: np.ndarray = dc.field(default_factory=lambda: np.zeros(0, np.float32))  # noiseless

    def __len__(self) -> int:
        return len(self.xyz)

    def __deepcopy__(self, memo):
        return self  # never mutated: Drake's value copies may share it

    @property
    def X_WS_start(self) -> RigidTransform:
        return self.slice_poses[0] if self.slice_poses else RigidTransform()

    @property
    def X_WS_end(self) -> RigidTransform:
        return self.slice_poses[-1] if self.slice_poses else RigidTransform()

    def slice_of_points(self) -> np.ndarray:
        """The slice (index into ``slice_times`` / ``slice_poses``) each point was fired in."""
        n = len(self.slice_poses)
        return np.clip((self.time / (self.period_s / n)).astype(int), 0, n - 1)

    def points_world(self) -> np.ndarray:
        """Each point placed with the true pose of its slice (what a perfect deskew gives)."""
        if not self.slice_poses:
            return self.xyz.astype(float)
        out = np.empty((len(self), 3))
        k = self.slice_of_points()
        for i, X in enumerate(self.slice_poses):
            m = k == i
            if np.any(m):
                out[m] = self.xyz[m] @ X.rotation().matrix().T + X.translation()
        return out

    def to_point_cloud(self, colour_by: str = "intensity") -> PointCloud:
        cloud = PointCloud(len(self), Fields(BaseField.kXYZs | BaseField.kRGBs))
        if len(self):
            cloud.mutable_xyzs()[:] = self.xyz.T
            cloud.mutable_rgbs()[:] = colour_points(self, colour_by).T
        return cloud

    @staticmethod
    def from_parts(sensor, stamp, part, slice_times, slice_poses, period) -> LidarScan:
        xyz, intensity, ring, time, rng, truth = part
        return LidarScan(
            sensor=sensor,
            stamp=stamp,
            xyz=xyz,
            intensity=intensity,
            ring=ring,
            time=time,
            range=rng,
            slice_times=slice_times,
            slice_poses=tuple(slice_poses),
            period_s=period,
            truth_range=truth,
        )

    @staticmethod
    def empty(sensor: str = "") -> LidarScan:
        z = np.zeros(0, np.float32)
        return LidarScan(
            sensor=sensor,
            stamp=0.0,
            xyz=np.zeros((0, 3), np.float32),
            intensity=z,
            ring=np.zeros(0, np.uint16),
            time=z,
            range=z,
        )


def colour_points(scan: LidarScan, colour_by: str) -> np.ndarray:
    """(N, 3) uint8 colours: a blue-to-yellow ramp over log intensity, or over the ring."""
    if colour_by == "ring":
        v = scan.ring / max(1.0, float(scan.ring.max(initial=1)))
    else:
        li = np.log10(np.maximum(scan.intensity, 1e-6))
        v = np.clip((li + 4.0) / 4.0, 0.0, 1.0)  # 1e-4 .. 1
    r = np.clip(255 * (1.5 * v - 0.25), 0, 255)
    g = np.clip(255 * (1.2 * v), 0, 255)
    b = np.clip(255 * (1.0 - v), 0, 255)
    return np.stack([r, g, b], axis=1).astype(np.uint8)
