"""The pole camera of seed 003 §2.4-2.6: a world-fixed Drake ``RgbdSensor`` (RenderEngineVtk),
2.5 m up, 640 x 480 at 30 fps, looking at the junction. Its images go to the
``CameraDetector`` (perception) and from there over the V2I link to the rover. Its calibration
(background, grid homography, MLR) is perception's: ``perception/camera_calibration.py``."""

import dataclasses as dc
import math

import numpy as np
from pydrake.geometry import (ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera,
                              MakeRenderEngineVtk, RenderCameraCore, RenderEngineVtkParams)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from lbdrake.errors import ScenarioError
from lbdrake.geometry.camera import camera_rotation, project
from lbdrake.sensors.stereo_camera import RENDERER

# Seed 003 §2.5: a 3 x 3 m grid of 7 x 7 points on the floor of the junction, as
# models/blind_corner.sdf draws it (x 0..3, y -1.5..1.5): the defaults of PoleCameraConfig's grid.
GRID_ORIGIN = (0.0, -1.5)
GRID_SIZE_M = 3.0
GRID_POINTS = 7


# Memory per pixel of one pole-camera frame: the rendered RGBA and depth images (8 bytes), the
# detector's bank of 8 int16 RGB noise frames (48) and its colour images and masks (~8).
BYTES_PER_PIXEL = 64
MAX_FRAME_MIB = 512
MAX_RATE_HZ = 120.0


# (No ``from __future__ import annotations`` in this module: Drake's YAML loader reads the field
# types of the config below as written.)
@dc.dataclass
class PoleCameraConfig:
    """The pole camera of seed 003 §2.4-2.6 / §3.2 (2.5 m high, 640 x 480, 30 fps, 90° FOV): the
    sensor alone. With its detector it is perception's ``InfrastructureCameraConfig``."""

    # On a 0.2 m bracket off the pole (pole axis at x 5.6, y -4.8), so rays clear the pole.
    position: list[float] = dc.field(default_factory=lambda: [5.45, -4.65, 2.5])
    look_at: list[float] = dc.field(default_factory=lambda: [0.8, 2.0, 0.0])
    hfov_deg: float = 90.0
    width: int = 640
    height: int = 480
    rate_hz: float = 30.0
    max_range_m: float = 30.0
    # Image brightness relative to normal light (seed 003 table 8 case 5: low light).
    brightness: float = 1.0
    # Read noise of the image (1 sigma, grey levels of 255).
    noise_sigma: float = 2.0
    # The ground grid the camera is calibrated on (seed 003 §2.5): its corner with the smallest
    # x and y, its side and its points per side. It must match the grid the world draws (a
    # generated junction sets it); the defaults are models/blind_corner.sdf's.
    grid_origin: list[float] = dc.field(default_factory=lambda: list(GRID_ORIGIN))
    grid_size_m: float = GRID_SIZE_M
    grid_points: int = GRID_POINTS

    def validate(self, prefix: str = "infrastructure_camera") -> None:
        """Checks the camera's own values; whether it sees the junction is ``check_sees_junction``."""
        if len(self.position) != 3 or len(self.look_at) != 3:
            raise ScenarioError(f"field '{prefix}': position and look_at need [x, y, z]")
        if not 0 < self.hfov_deg < 180:
            raise ScenarioError(f"field '{prefix}.hfov_deg': must be in (0, 180), got {self.hfov_deg}")
        for name in ("width", "height", "rate_hz", "max_range_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0, got {v!r}")
        mib = self.width * self.height * BYTES_PER_PIXEL / 2 ** 20
        if mib > MAX_FRAME_MIB:
            raise ScenarioError(f"field '{prefix}.width': {self.width} x {self.height} px would take ~{mib:.0f} MiB per "
                                f"frame ({BYTES_PER_PIXEL} bytes per pixel), beyond {MAX_FRAME_MIB} MiB")
        if self.rate_hz > MAX_RATE_HZ:
            raise ScenarioError(f"field '{prefix}.rate_hz': must be in (0, {MAX_RATE_HZ:g}] fps, got {self.rate_hz}")
        if math.dist(self.position, self.look_at) < 1e-6:
            raise ScenarioError(f"field '{prefix}.look_at': equals the camera position")
        if not 0 < self.brightness <= 2:
            raise ScenarioError(f"field '{prefix}.brightness': in (0, 2], got {self.brightness}")
        if not (math.isfinite(self.noise_sigma) and self.noise_sigma >= 0):
            raise ScenarioError(f"field '{prefix}.noise_sigma': must be >= 0, got {self.noise_sigma!r}")
        if len(self.grid_origin) != 2 or not all(map(math.isfinite, self.grid_origin)):
            raise ScenarioError(f"field '{prefix}.grid_origin': expected [x, y]")
        if not (math.isfinite(self.grid_size_m) and self.grid_size_m > 0):
            raise ScenarioError(f"field '{prefix}.grid_size_m': must be > 0, got {self.grid_size_m!r}")
        if self.grid_points < 3:
            raise ScenarioError(f"field '{prefix}.grid_points': at least 3 per side for a homography, "
                                f"got {self.grid_points}")

    def grid_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """The grid's x and y lines."""
        steps = np.linspace(0.0, self.grid_size_m, self.grid_points)
        return self.grid_origin[0] + steps, self.grid_origin[1] + steps


def intrinsics(cfg) -> tuple[float, float, float, float]:
    fx = cfg.width / 2.0 / math.tan(math.radians(cfg.hfov_deg) / 2.0)
    return fx, fx, cfg.width / 2.0, cfg.height / 2.0


def camera_pose(cfg) -> RigidTransform:
    """X_WC of the pole camera (C: x right, y down, z forward)."""
    return RigidTransform(camera_rotation(cfg.position, cfg.look_at), np.asarray(cfg.position, float))


def add_infrastructure_camera(builder, scene_graph, cfg, name: str = "pole_camera") -> RgbdSensor:
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))
    fx, fy, cx, cy = intrinsics(cfg)
    info = CameraInfo(cfg.width, cfg.height, fx, fy, cx, cy)
    core = RenderCameraCore(RENDERER, info, ClippingRange(0.05, 100.0), RigidTransform())
    sensor = builder.AddSystem(RgbdSensor(scene_graph.world_frame_id(), camera_pose(cfg),
                                          ColorRenderCamera(core, False),
                                          DepthRenderCamera(core, DepthRange(0.1, 60.0))))
    sensor.set_name(name)
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def check_sees_junction(cfg) -> None:
    """The calibration grid must be in front of the camera and inside its image."""
    X_WC = camera_pose(cfg)
    xs, ys = cfg.grid_xy()
    g = np.array([(x, y, 0.0) for x in xs for y in ys])
    depth = (g - X_WC.translation()) @ X_WC.rotation().matrix()[:, 2]
    uv = project(g, X_WC, *intrinsics(cfg))
    inside = (depth > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < cfg.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cfg.height)
    if not inside.all():
        raise ScenarioError(
            f"field 'infrastructure_camera': the camera at {list(cfg.position)} looking at {list(cfg.look_at)} "
            f"does not see the junction: {int((~inside).sum())} of {len(g)} calibration grid points "
            f"(x {xs[0]:.2f}..{xs[-1]:.2f}, y {ys[0]:.2f}..{ys[-1]:.2f} m) fall outside its image")
