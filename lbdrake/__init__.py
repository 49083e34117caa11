"""lbdrake: lidar + stereo + IMU navigation and collision-aware braking, simulated in Drake."""

__version__ = "0.1.0"
