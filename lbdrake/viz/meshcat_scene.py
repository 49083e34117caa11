"""Meshcat extras beyond the SceneGraph geometry: paths, the pole camera, perceived obstacles."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from lbdrake.perception.obstacles import ObstacleList

_SOURCE_COLOURS = {"lidar": Rgba(1.0, 0.1, 0.1, 0.45), "camera": Rgba(0.1, 0.8, 1.0, 0.45)}
_SLOTS = 8


def draw_static_scene(meshcat: Meshcat, scenario, vehicles) -> None:
    """Paths, the pole camera and a viewpoint over the junction."""
    if scenario.visualization.show_paths:
        # Ego path yellow, agents red (the rover itself is orange).
        colours = [Rgba(1.0, 0.9, 0.1, 1.0)] + [Rgba(0.85, 0.05, 0.05, 1.0)] * (len(vehicles) - 1)
        for v, colour in zip(vehicles, colours):
            s = np.linspace(-3.0, v.path.length, 200)
            pts = np.array([v.path.point_at(x) for x in s])
            xyz = np.vstack([pts.T, np.full(len(pts), 0.01)])
            meshcat.SetLine(f"/paths/{v.name}", xyz, 3.0, colour)
    cam = scenario.infrastructure_camera
    meshcat.SetObject("/infrastructure/camera", Box(0.12, 0.08, 0.08), Rgba(0.1, 0.1, 0.1, 1.0))
    meshcat.SetTransform("/infrastructure/camera", RigidTransform(np.asarray(cam.position, float)))
    meshcat.SetCameraPose(camera_in_world=[-5.0, -7.0, 7.0], target_in_world=[1.5, 0.0, 0.0])


class PerceptionVisualizer(LeafSystem):
    """Shows moving obstacles as the controller receives them: translucent boxes coloured by
    source (lidar red, camera cyan), recorded into the replay."""

    def __init__(self, meshcat: Meshcat, period_s: float, prefix: str = "/perceived"):
        super().__init__()
        self.set_name("perception_visualizer")
        self._meshcat = meshcat
        self._prefix = prefix
        self._obstacles = self.DeclareAbstractInputPort("obstacles", AbstractValue.Make(ObstacleList()))
        for k in range(_SLOTS):
            meshcat.SetObject(f"{prefix}/{k}", Box(1.0, 1.0, 1.0), _SOURCE_COLOURS["lidar"])
            meshcat.SetProperty(f"{prefix}/{k}", "visible", False)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context):
        t = context.get_time()
        moving = [o for o in self._obstacles.Eval(context) if not o.static][:_SLOTS]
        for k in range(_SLOTS):
            path = f"{self._prefix}/{k}"
            if k < len(moving):
                o = moving[k]
                X = RigidTransform(RotationMatrix.MakeZRotation(o.yaw), [o.p_W[0], o.p_W[1], 0.35])
                self._meshcat.SetTransform(path, X, time_in_recording=t)
                self._meshcat.SetProperty(path, "scale", [2 * o.half_extents[0] + 0.05,
                                                          2 * o.half_extents[1] + 0.05, 0.7],
                                          time_in_recording=t)
                self._meshcat.SetProperty(path, "color",
                                          list(_SOURCE_COLOURS.get(o.source, _SOURCE_COLOURS["lidar"]).rgba),
                                          time_in_recording=t)
            self._meshcat.SetProperty(path, "visible", k < len(moving), time_in_recording=t)
