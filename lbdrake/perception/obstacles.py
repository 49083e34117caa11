"""The value that perception hands to the controller: a list of obstacles on the ground plane.

Oracle perception and (later) the sensor pipelines all publish ``ObstacleList`` on a port named
``obstacles``, so the controller never knows which produced it."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np


@dc.dataclass(frozen=True)
class Obstacle:
    id: int                      # stable identity (a track id, or the body index for the oracle)
    name: str                    # what it is, when known ("rc_car", "far_wall"); "" otherwise
    source: str                  # "lidar", "camera", "stereo", ...
    stamp: float                 # capture time of the measurement (s, simulation clock)
    p_W: tuple[float, float]     # footprint centre in the world frame
    yaw: float                   # footprint orientation (rad)
    half_extents: tuple[float, float]  # footprint half length / half width (m)
    v_W: tuple[float, float] = (0.0, 0.0)  # ground velocity (m/s)
    static: bool = False         # part of the fixed structure (walls)
    velocity_known: bool = True  # False for a new detection whose velocity is not estimated yet
    z_range: tuple[float, float] = (0.0, math.inf)   # bottom and top above the ground (m)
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
        return self          # immutable: Drake's Value copies need not copy it


@dc.dataclass(frozen=True)
class ObstacleList:
    obstacles: tuple[Obstacle, ...] = ()

    def __len__(self) -> int:
        return len(self.obstacles)

    def __iter__(self):
        return iter(self.obstacles)

    def __deepcopy__(self, memo):
        return self          # immutable
