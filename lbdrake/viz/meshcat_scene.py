"""Meshcat extras beyond the SceneGraph geometry: paths, the pole camera, perceived obstacles."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Meshcat, Rgba
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem

from lbdrake.control.collision_aware_controller import ControllerStatus, Mode
from lbdrake.faults.timeline import active
from lbdrake.messages import LidarScan, ObstacleList, colour_points

_SOURCE_COLOURS = {"lidar": Rgba(1.0, 0.1, 0.1, 0.45), "camera": Rgba(0.1, 0.8, 1.0, 0.45)}
_SLOTS = 8


def draw_static_scene(meshcat: Meshcat, vehicles, show_paths: bool, camera_position) -> None:
    """Paths, the pole camera and a viewpoint over the junction."""
    if show_paths:
        # Ego path yellow, agents red (the rover itself is orange).
        colours = [Rgba(1.0, 0.9, 0.1, 1.0)] + [Rgba(0.85, 0.05, 0.05, 1.0)] * (len(vehicles) - 1)
        for v, colour in zip(vehicles, colours):
            s = np.linspace(-3.0, v.path.length, 200)
            pts = np.array([v.path.point_at(x) for x in s])
            xyz = np.vstack([pts.T, np.full(len(pts), 0.01)])
            meshcat.SetLine(f"/paths/{v.name}", xyz, 3.0, colour)
    meshcat.SetObject("/infrastructure/camera", Box(0.12, 0.08, 0.08), Rgba(0.1, 0.1, 0.1, 1.0))
    meshcat.SetTransform("/infrastructure/camera", RigidTransform(np.asarray(camera_position, float)))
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
                self._meshcat.SetProperty(
                    path,
                    "scale",
                    [2 * o.half_extents[0] + 0.05, 2 * o.half_extents[1] + 0.05, 0.7],
                    time_in_recording=t,
                )
                self._meshcat.SetProperty(
                    path,
                    "color",
                    list(_SOURCE_COLOURS.get(o.source, _SOURCE_COLOURS["lidar"]).rgba),
                    time_in_recording=t,
                )
            self._meshcat.SetProperty(path, "visible", k < len(moving), time_in_recording=t)


class LidarCloudRecorder(LeafSystem):
    """Shows each new lidar scan in Meshcat, in the world frame (each slice placed with the pose
    it was cast from), and records it into the replay: every ``every``-th scan becomes its own
    cloud object, visible from its scan's end until the next recorded one."""

    def __init__(
        self,
        meshcat: Meshcat,
        sensor: str,
        period_s: float,
        every: int = 2,
        voxel_m: float = 0.1,
        colour_by: str = "intensity",
        point_size: float = 0.04,
    ):
        super().__init__()
        self.set_name(f"{sensor}_cloud_recorder")
        self._meshcat = meshcat
        self._prefix = f"/sensors/{sensor}"
        self._every = max(1, int(every))
        self._voxel = voxel_m
        self._colour_by = colour_by
        self._point_size = point_size
        self._scan = self.DeclareAbstractInputPort("scan", AbstractValue.Make(LidarScan.empty()))
        self._seen = {"count": 0, "last_stamp": None, "last_path": None}
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context):
        scan = self._scan.Eval(context)
        seen = self._seen  # publish-side bookkeeping only; outputs never depend on it
        if len(scan) == 0 or scan.stamp == seen["last_stamp"]:
            return
        seen["last_stamp"] = scan.stamp
        k = seen["count"]
        seen["count"] += 1
        if k % self._every:
            return
        p = scan.points_world()
        keys = np.floor(p / self._voxel).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        rgb = colour_points(scan, self._colour_by)[first]
        cloud = PointCloud(len(first), Fields(BaseField.kXYZs | BaseField.kRGBs))
        cloud.mutable_xyzs()[:] = p[first].T
        cloud.mutable_rgbs()[:] = rgb.T
        path = f"{self._prefix}/{k // self._every}"
        t = context.get_time()
        self._meshcat.SetObject(path, cloud, self._point_size)
        self._meshcat.SetProperty(path, "visible", False, time_in_recording=0.0)
        self._meshcat.SetProperty(path, "visible", True, time_in_recording=t)
        if seen["last_path"] is not None:
            self._meshcat.SetProperty(seen["last_path"], "visible", False, time_in_recording=t)
            self._meshcat.SetProperty(seen["last_path"], "visible", False)
        seen["last_path"] = path


_MODE_COLOURS = [Rgba(0.1, 0.8, 0.2, 0.9), Rgba(1.0, 0.8, 0.0, 0.9), Rgba(0.9, 0.1, 0.1, 0.9)]


def draw_junction(meshcat: Meshcat, approaches, camera=None) -> None:
    """The conflict zone of each hidden approach (where its lane crosses the rover's path) and,
    given the pole camera's config (connected policies), its view frustum on the ground."""
    from lbdrake.sensors.infrastructure_camera import camera_pose, intrinsics

    for a in approaches:
        p0 = np.asarray(a.lane[0], float)
        meshcat.SetObject(f"/junction/conflict_zone/{a.name}", Box(0.6, 0.9, 0.01), Rgba(1.0, 0.85, 0.0, 0.35))
        meshcat.SetTransform(f"/junction/conflict_zone/{a.name}", RigidTransform([p0[0], p0[1], 0.012]))
    if camera is not None:
        cam = camera
        X_WC = camera_pose(cam)
        fx, fy, cx, cy = intrinsics(cam)
        p_W = X_WC.translation()
        starts, ends = [], []
        corners = []
        for u, v in ((0, 0), (cam.width, 0), (cam.width, cam.height), (0, cam.height)):
            d = X_WC.rotation().multiply(np.array([(u - cx) / fx, (v - cy) / fy, 1.0]))
            d /= np.linalg.norm(d)
            reach = min(-p_W[2] / d[2] if d[2] < -1e-6 else np.inf, cam.max_range_m)
            corners.append(p_W + reach * d)
        for k, c in enumerate(corners):
            starts += [p_W, c]
            ends += [c, corners[(k + 1) % 4]]
        meshcat.SetLineSegments(
            "/infrastructure/camera_frustum", np.array(starts).T, np.array(ends).T, 1.5, Rgba(0.1, 0.8, 1.0, 0.8)
        )


class ControllerVisualizer(LeafSystem):
    """The controller's view, recorded into the replay: its mode as a lamp over the rover (green
    cruise, amber slow, red stop), each moving obstacle's predicted motion over the controller's
    horizon (a bar from where it is to where it will be), and, under caution, the phantom agent
    at the edge of what the rover sees of each hidden approach."""

    def __init__(self, meshcat: Meshcat, period_s: float, horizon_s: float, approaches=(), prefix: str = "/controller"):
        super().__init__()
        self.set_name("controller_visualizer")
        self._meshcat = meshcat
        self._prefix = prefix
        self._horizon = horizon_s
        self._approaches = list(approaches)
        self._status = self.DeclareVectorInputPort("status", len(ControllerStatus.get_fields()))
        self._ego = self.DeclareVectorInputPort("ego_state", 6)
        self._obstacles = self.DeclareAbstractInputPort("obstacles", AbstractValue.Make(ObstacleList()))
        self._visible = self.DeclareVectorInputPort("visible_length", max(1, len(self._approaches)))
        meshcat.SetObject(f"{prefix}/mode", Box(0.15, 0.15, 0.15), _MODE_COLOURS[0])
        for k in range(_SLOTS):
            meshcat.SetObject(f"{prefix}/prediction/{k}", Box(1.0, 1.0, 1.0), Rgba(1.0, 0.4, 1.0, 0.5))
            meshcat.SetProperty(f"{prefix}/prediction/{k}", "visible", False)
        for a in self._approaches:
            meshcat.SetObject(f"{prefix}/phantom/{a.name}", Box(0.45, 0.3, a.height_m), Rgba(0.6, 0.2, 0.9, 0.6))
            meshcat.SetProperty(f"{prefix}/phantom/{a.name}", "visible", False)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context):
        t = context.get_time()
        m = self._meshcat
        status = ControllerStatus(self._status.Eval(context))
        x = self._ego.Eval(context)
        mode = Mode(int(status.mode))
        m.SetTransform(f"{self._prefix}/mode", RigidTransform([x[0], x[1], 0.9]), time_in_recording=t)
        m.SetProperty(f"{self._prefix}/mode", "color", list(_MODE_COLOURS[mode].rgba), time_in_recording=t)
        moving = [o for o in self._obstacles.Eval(context) if not o.static and np.hypot(*o.v_W) > 0.1][:_SLOTS]
        for k in range(_SLOTS):
            path = f"{self._prefix}/prediction/{k}"
            if k < len(moving):
                o = moving[k]
                p0 = o.predicted_center(t)
                p1 = o.predicted_center(t + self._horizon)
                d = p1 - p0
                length = float(np.linalg.norm(d))
                mid = (p0 + p1) / 2
                X = RigidTransform(RotationMatrix.MakeZRotation(float(np.arctan2(d[1], d[0]))), [mid[0], mid[1], 0.05])
                m.SetTransform(path, X, time_in_recording=t)
                m.SetProperty(path, "scale", [max(length, 0.01), 0.06, 0.02], time_in_recording=t)
            m.SetProperty(path, "visible", k < len(moving), time_in_recording=t)
        if self._approaches and self._visible.HasValue(context):
            seen = self._visible.Eval(context)
            for a, s_seen in zip(self._approaches, seen):
                lane = np.asarray(a.lane, float)
                u = (lane[-1] - lane[0]) / np.linalg.norm(lane[-1] - lane[0])
                p = lane[0] + u * min(float(s_seen), float(np.linalg.norm(lane[-1] - lane[0])))
                path = f"{self._prefix}/phantom/{a.name}"
                m.SetTransform(
                    path,
                    RigidTransform(
                        RotationMatrix.MakeZRotation(float(np.arctan2(u[1], u[0]))), [p[0], p[1], a.height_m / 2]
                    ),
                    time_in_recording=t,
                )
                m.SetProperty(path, "visible", True, time_in_recording=t)


# One colour per fault target, for the fault markers.
_FAULT_COLOURS = {
    "lidar": Rgba(1.0, 0.15, 0.15, 0.9),
    "stereo": Rgba(1.0, 0.55, 0.0, 0.9),
    "pole_camera": Rgba(0.1, 0.6, 1.0, 0.9),
    "v2i": Rgba(0.2, 0.3, 1.0, 0.9),
    "imu": Rgba(0.8, 0.2, 0.9, 0.9),
    "gnss": Rgba(0.3, 0.8, 0.3, 0.9),
    "scan_matcher": Rgba(0.9, 0.9, 0.1, 0.9),
}
# Markers of the rover's own producers stack above its mode lamp (at 0.9 m), one per fault.
_FAULT_BASE_Z_M, _FAULT_STEP_Z_M = 1.1, 0.18


class FaultVisualizer(LeafSystem):
    """The scenario's fault timeline in the replay: per fault, a marker named after it
    (``/faults/<k>_<target>_<kind>``, so Meshcat's scene tree says which) in its target's colour,
    shown while the fault lasts -- over the rover for its own producers, on the pole for the
    pole camera and the link."""

    def __init__(self, meshcat: Meshcat, period_s: float, faults, camera_position=None, prefix: str = "/faults"):
        super().__init__()
        self.set_name("fault_visualizer")
        self._meshcat = meshcat
        self._faults = list(faults)
        self._paths = [f"{prefix}/{k}_{f.target}_{f.kind}" for k, f in enumerate(self._faults)]
        self._pole = None if camera_position is None else np.asarray(camera_position, float)
        self._ego = self.DeclareVectorInputPort("ego_state", 6)
        for f, path in zip(self._faults, self._paths):
            meshcat.SetObject(path, Box(0.12, 0.12, 0.12), _FAULT_COLOURS[f.target])
            meshcat.SetProperty(path, "visible", False)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _on_pole(self, f) -> bool:
        return f.target in ("pole_camera", "v2i") and self._pole is not None

    def _publish(self, context):
        t = context.get_time()
        x = self._ego.Eval(context)
        m = self._meshcat
        for k, (f, path) in enumerate(zip(self._faults, self._paths)):
            on = active([(f.start_s, f.end_s)], t)
            if self._on_pole(f):
                p = self._pole + [0.0, 0.0, 0.25 + _FAULT_STEP_Z_M * k]
            else:
                p = np.array([x[0], x[1], _FAULT_BASE_Z_M + _FAULT_STEP_Z_M * k])
            m.SetTransform(path, RigidTransform(p), time_in_recording=t)
            m.SetProperty(path, "visible", on, time_in_recording=t)
