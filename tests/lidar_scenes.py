"""Small SceneGraph scenes for lidar tests: static geometry plus a sensor frame whose pose is a
function of time, so that a Lidar can be run through its ports in a real diagram."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    HalfSpace,
    PerceptionProperties,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from lbdrake.geometry.scene_raycaster import SceneRaycaster
from lbdrake.sensors.lidar import Lidar, LidarConfig


class MovingFrame(LeafSystem):
    """FramePoseVector output: frame F at X_WF(t) = translation p0 + v t, yaw fixed."""

    def __init__(self, source_id, frame_id, p0, v, yaw=0.0):
        super().__init__()
        self._source, self._frame = source_id, frame_id
        self._p0, self._v, self._yaw = np.asarray(p0, float), np.asarray(v, float), yaw
        self.DeclareAbstractOutputPort("poses", lambda: AbstractValue.Make(FramePoseVector()), self._calc)

    def pose(self, t):
        return RigidTransform(RotationMatrix.MakeZRotation(self._yaw), self._p0 + self._v * t)

    def _calc(self, context, output):
        poses = FramePoseVector()
        poses.set_value(self._frame, self.pose(context.get_time()))
        output.set_value(poses)


def lidar_rig(config: LidarConfig, shapes, p0=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), seed=0, ground=False):
    """shapes: list of (name, Shape, X_WG). Returns (simulator, lidar, mover)."""
    builder, lidar, mover = _lidar_diagram(config, shapes, p0, v, seed, ground)
    return Simulator(builder.Build()), lidar, mover


def lidar_detector_rig(config: LidarConfig, shapes, detector_config, seed=0, ground=True):
    """A resting lidar at the world origin whose scans feed an ObstacleDetector at the lidar's
    rate (as the builder wires it), the vehicle pose fixed at the origin. Returns (simulator,
    lidar, detector)."""
    from pydrake.systems.primitives import ConstantVectorSource

    from lbdrake.perception.obstacle_detector import ObstacleDetector

    builder, lidar, _ = _lidar_diagram(config, shapes, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), seed, ground)
    detector = builder.AddSystem(ObstacleDetector(detector_config, lidar.X_BS, rate_hz=lidar.spec.rotation_rate_hz))
    builder.Connect(lidar.GetOutputPort("scan"), detector.GetInputPort("scan"))
    ego = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(ego.get_output_port(), detector.GetInputPort("ego_state"))
    return Simulator(builder.Build()), lidar, detector


def moving_target_rig(config: LidarConfig, shapes, p0, v, seed=0):
    """A lidar resting at the world origin and ``shapes`` (list of (name, Shape, X_TG)) fixed to
    a target frame T at X_WT(t) = p0 + v t. Returns (simulator, lidar, target mover)."""
    builder, lidar, _ = _lidar_diagram(config, [], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), seed, False, shapes, p0, v)
    target = [s for s in builder.GetSystems() if s.get_name() == "target_mover"][0]
    return Simulator(builder.Build()), lidar, target


def _lidar_diagram(config, shapes, p0, v, seed, ground, target_shapes=(), target_p0=None, target_v=None):
    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    src = sg.RegisterSource("rig")
    for name, shape, X in shapes:
        gid = sg.RegisterAnchoredGeometry(src, GeometryInstance(X, shape, name))
        sg.AssignRole(src, gid, PerceptionProperties())
    if ground:
        gid = sg.RegisterAnchoredGeometry(src, GeometryInstance(RigidTransform(), HalfSpace(), "ground"))
        sg.AssignRole(src, gid, PerceptionProperties())
    body = sg.RegisterFrame(src, GeometryFrame("sensor_body"))
    mover = builder.AddSystem(MovingFrame(src, body, p0, v))
    builder.Connect(mover.get_output_port(), sg.get_source_pose_port(src))
    if target_shapes:
        target_src = sg.RegisterSource("target")
        frame = sg.RegisterFrame(target_src, GeometryFrame("target"))
        for name, shape, X in target_shapes:
            gid = sg.RegisterGeometry(target_src, frame, GeometryInstance(X, shape, name))
            sg.AssignRole(target_src, gid, PerceptionProperties())
        target = builder.AddSystem(MovingFrame(target_src, frame, target_p0, target_v))
        target.set_name("target_mover")
        builder.Connect(target.get_output_port(), sg.get_source_pose_port(target_src))
    raycaster = SceneRaycaster(sg.model_inspector(), static_poses={}, exclude_frames=[body])
    lidar = builder.AddSystem(Lidar(config, raycaster, body, seed=seed))
    builder.Connect(sg.get_query_output_port(), lidar.GetInputPort("query"))
    return builder, lidar, mover


def first_scan(sim, lidar):
    """Runs until the first revolution is published and returns it."""
    period = 1.0 / lidar.spec.rotation_rate_hz
    sim.AdvanceTo(period + 0.75 * period / lidar.pattern.slices)
    return lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(sim.get_context()))


def room(half=20.0, height=10.0):
    """Six overlapping walls enclosing the origin: every ray returns. The room is off-centre so
    that no ray of a symmetric beam pattern runs exactly along a triangle edge (Embree's fast
    mode may miss such grazing hits)."""
    t, c = 0.2, np.array([0.37, -0.23, 0.11])
    L, H = 2 * half + 2, 2 * height + 2
    return [
        ("wall_px", Box(t, L, H), RigidTransform(c + [half, 0, 0])),
        ("wall_nx", Box(t, L, H), RigidTransform(c + [-half, 0, 0])),
        ("wall_py", Box(L, t, H), RigidTransform(c + [0, half, 0])),
        ("wall_ny", Box(L, t, H), RigidTransform(c + [0, -half, 0])),
        ("ceiling", Box(L, L, t), RigidTransform(c + [0, 0, height])),
        ("floor", Box(L, L, t), RigidTransform(c + [0, 0, -height])),
    ]
