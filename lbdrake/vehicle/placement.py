"""Checks of where the vehicles start, before anything is simulated: no vehicle starts inside a
wall, a static object or another vehicle, and no path leaves the world. Used by the scenario's
validation (a mistake here would otherwise be reported as a collision at t = 0.001 s)."""

from __future__ import annotations

import math
import threading

import numpy as np
from pydrake.geometry import Box, Cylinder, SceneGraph, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import PlanarJoint
from pydrake.systems.framework import DiagramBuilder

from lbdrake.control.path import Path
from lbdrake.errors import ScenarioError
from lbdrake.geometry.bodies import body_samples, footprint
from lbdrake.paths import add_lbdrake_package, resolve_model_uri
from lbdrake.vehicle.stages import start_pose

# How far a path may run beyond the world's geometry (m): the approach of a road past its walls.
PATH_MARGIN_M = 2.0
# Penetrations shallower than this are contact (a vehicle on a collision ground), not overlap.
TOUCH_M = 0.01


class PlacementChecker:
    """The world, the vehicles on their paths and the static objects, loaded once (a sweep's
    trials differ in where the vehicles start, not in what is loaded); ``check`` places the
    vehicles at their starts. ``vehicles``: (field prefix, name, model, path) for the rover and
    each agent; ``static_objects``: (field prefix, name, model, pose [x, y, yaw_deg]). Raises
    ScenarioError naming the field of a path that leaves the world when built."""

    def __init__(self, world_file: str, vehicles, static_objects):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        parser = Parser(plant)
        parser.SetAutoRenaming(True)
        add_lbdrake_package(parser.package_map())
        (world,) = parser.AddModels(str(resolve_model_uri(world_file)))
        loaded = []
        for prefix, name, model, path in vehicles:
            (instance,) = parser.AddModels(str(resolve_model_uri(model)))
            body = plant.GetBodyByName("body", instance)
            joint = plant.AddJoint(PlanarJoint(f"{name}_planar", plant.world_frame(), body.body_frame()))
            loaded.append((prefix, name, body, joint, Path(path)))
        self._owners = {}
        for prefix, name, model, pose in static_objects:
            (instance,) = parser.AddModels(str(resolve_model_uri(model)))
            body = plant.GetBodyByName("body", instance)
            plant.WeldFrames(
                plant.world_frame(),
                body.body_frame(),
                RigidTransform(RotationMatrix.MakeZRotation(math.radians(pose[2])), [pose[0], pose[1], 0.0]),
            )
            self._owners[instance] = (f"{prefix}.pose", f"static object '{name}'")
        plant.Finalize()
        _check_paths_in_world(plant, scene_graph, world, loaded)
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self._plant, self._scene_graph, self._world = plant, scene_graph, world
        # Each vehicle's footprint (its front is where its start puts it on the path).
        self._vehicles = [
            (prefix, name, body, joint, path, footprint(body_samples(plant, scene_graph, body, 0.05)))
            for prefix, name, body, joint, path in loaded
        ]
        self._lock = threading.Lock()  # one context: one check at a time

    def check(self, starts_s_m) -> None:
        """Raises ScenarioError naming the first vehicle or object that overlaps something when
        the vehicles start at ``starts_s_m`` (one per vehicle, in order)."""
        with self._lock:
            plant_context = self._plant.GetMyMutableContextFromRoot(self._context)
            owners = dict(self._owners)
            for (prefix, name, body, joint, path, (centre, half)), start_s in zip(
                self._vehicles, starts_s_m, strict=True
            ):
                x, y, yaw = start_pose(path, start_s, float(centre[0] + half[0]))
                joint.set_pose(plant_context, [x, y], yaw)
                owners[body.model_instance()] = (f"{prefix}.start_s_m", f"'{name}'")
            _report_overlaps(self._plant, self._scene_graph, self._context, owners, self._world)


def _check_paths_in_world(plant, scene_graph: SceneGraph, world, loaded) -> None:
    lo, hi = _world_extent(plant, scene_graph, world)
    for prefix, name, _, _, path in loaded:
        for p in path.points:
            if np.any(p < lo[:2] - PATH_MARGIN_M) or np.any(p > hi[:2] + PATH_MARGIN_M):
                raise ScenarioError(
                    f"field '{prefix}.path': point [{p[0]:g}, {p[1]:g}] of {name}'s path leaves the world "
                    f"(its geometry spans x {lo[0]:.1f}..{hi[0]:.1f}, y {lo[1]:.1f}..{hi[1]:.1f} m)"
                )


def _world_extent(plant, scene_graph, world) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of the world model's geometry (collision and visual, e.g. its ground tiles)."""
    inspector = scene_graph.model_inspector()
    ctx = plant.CreateDefaultContext()
    los, his = [], []
    for index in plant.GetBodyIndices(world):
        body = plant.get_body(index)
        X_WB = plant.EvalBodyPoseInWorld(ctx, body)
        fid = plant.GetBodyFrameIdIfExists(index)
        if fid is None:
            continue
        for gid in inspector.GetGeometries(fid):
            box = _shape_extent(inspector.GetShape(gid), X_WB @ inspector.GetPoseInFrame(gid))
            if box is not None:
                los.append(box[0])
                his.append(box[1])
    if not los:
        return np.full(3, -np.inf), np.full(3, np.inf)
    return np.min(los, axis=0), np.max(his, axis=0)


def _shape_extent(shape, X_WG) -> tuple[np.ndarray, np.ndarray] | None:
    """World bounding box of one shape at X_WG; boxes, cylinders and spheres exactly from their
    size (so that a scenario check loads no Open3D), other shapes from Open3D's mesh of them."""
    R, p = X_WG.rotation().matrix(), X_WG.translation()
    if isinstance(shape, Box):
        half = np.abs(R) @ (0.5 * np.array([shape.width(), shape.depth(), shape.height()]))
    elif isinstance(shape, Cylinder):
        # Along world axis k: the axis a's share of the half length plus the rim's r sqrt(1 - a_k^2).
        a = R[:, 2]
        half = np.abs(a) * 0.5 * shape.length() + shape.radius() * np.sqrt(np.maximum(0.0, 1.0 - a * a))
    elif isinstance(shape, Sphere):
        half = np.full(3, shape.radius())
    else:
        from lbdrake.geometry.scene_raycaster import shape_to_open3d

        try:
            v = np.asarray(shape_to_open3d(shape).vertices) @ R.T + p
        except ValueError:
            return None
        return v.min(axis=0), v.max(axis=0)
    return p - half, p + half


def _report_overlaps(plant, scene_graph, context, owners: dict, world) -> None:
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()

    def owner(gid):
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
        return body.model_instance() if body is not None else None

    for pair in query.ComputePointPairPenetration():
        if pair.depth < TOUCH_M:
            continue  # resting on or touching: not inside
        a, b = owner(pair.id_A), owner(pair.id_B)
        movers = [m for m in (a, b) if m in owners and owners[m][0].endswith("start_s_m")]
        if not movers or a == b:
            continue
        # Two vehicles: name the agent's start (the rover is what the scenario is about).
        movers.sort(key=lambda m: owners[m][0].startswith("ego."))
        field, what = owners[movers[0]]
        other = b if movers[0] == a else a
        other_name = (
            "the world's " + inspector.GetName(inspector.GetFrameId(pair.id_B if other == b else pair.id_A))
            if other == world
            else owners.get(other, ("", plant.GetModelInstanceName(other)))[1]
        )
        raise ScenarioError(
            f"field '{field}': {what} starts inside {other_name} ({pair.depth * 100:.0f} cm deep); move its start"
        )
