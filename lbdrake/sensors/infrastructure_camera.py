"""The pole camera of seed 003 §2.4-2.6: a world-fixed Drake ``RgbdSensor`` (RenderEngineVtk),
2.5 m up, 640 x 480 at 30 fps, looking at the junction. Its images go to the
``CameraDetector`` (perception) and from there over the V2I link to the rover. Its calibration
(background, grid homography, MLR) is perception's: ``perception/camera_calibration.py``."""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import (ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera,
                              MakeRenderEngineVtk, RenderCameraCore, RenderEngineVtkParams)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from lbdrake.geometry.camera import camera_rotation, project
from lbdrake.sensors.stereo_camera import RENDERER
from lbdrake.errors import ScenarioError

# Seed 003 §2.5: a 3 x 3 m grid of 7 x 7 points on the floor of the junction.
GRID_ORIGIN = (0.25, -1.5)
GRID_SIZE_M = 3.0
GRID_POINTS = 7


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
    xs = GRID_ORIGIN[0] + np.linspace(0, GRID_SIZE_M, GRID_POINTS)
    ys = GRID_ORIGIN[1] + np.linspace(0, GRID_SIZE_M, GRID_POINTS)
    g = np.array([(x, y, 0.0) for x in xs for y in ys])
    depth = (g - X_WC.translation()) @ X_WC.rotation().matrix()[:, 2]
    uv = project(g, X_WC, *intrinsics(cfg))
    inside = (depth > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < cfg.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cfg.height)
    if not inside.all():
        raise ScenarioError(
            f"field 'infrastructure_camera': the camera at {list(cfg.position)} looking at {list(cfg.look_at)} "
            f"does not see the junction: {int((~inside).sum())} of {len(g)} calibration grid points "
            f"(x {xs[0]:.2f}..{xs[-1]:.2f}, y {ys[0]:.2f}..{ys[-1]:.2f} m) fall outside its image")
