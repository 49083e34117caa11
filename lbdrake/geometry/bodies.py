"""Facts about the plant's bodies that several stages need: their surface samples and footprints,
their collision geometries, whether they are welded to the world, and their display names."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.tree import BodyIndex

from lbdrake.geometry.shapes import shape_samples


def is_world(plant, body) -> bool:
    return body.index() == plant.world_body().index()


def body_samples(plant, scene_graph, body, spacing: float) -> np.ndarray:
    """Surface sample points of a body's collision shapes (and of bodies welded to it, except the
    world), in the body frame."""
    inspector = scene_graph.model_inspector()
    ctx = plant.CreateDefaultContext()
    welded = plant.GetBodiesWeldedTo(body)
    # Static bodies (welded to the world): only their own shapes, not the whole world's.
    bodies = [body] if any(is_world(plant, b) for b in welded) else [b for b in welded if not is_world(plant, b)]
    samples = []
    for b in bodies:
        X_BBi = plant.CalcRelativeTransform(ctx, body.body_frame(), b.body_frame())
        for gid in plant.GetCollisionGeometriesForBody(b):
            samples.append(shape_samples(inspector.GetShape(gid), X_BBi @ inspector.GetPoseInFrame(gid), spacing))
    return np.concatenate(samples)


def visual_box(plant, scene_graph, body, spacing: float = 0.05) -> tuple[np.ndarray, np.ndarray] | None:
    """Corners (lo, hi) of the body-frame box around what is drawn on ``body`` itself (what a
    camera can see of it); None when nothing is."""
    inspector = scene_graph.model_inspector()
    samples = [
        shape_samples(inspector.GetShape(gid), inspector.GetPoseInFrame(gid), spacing)
        for gid in plant.GetVisualGeometriesForBody(body)
    ]
    if not samples:
        return None
    pts = np.concatenate(samples)
    return pts.min(axis=0), pts.max(axis=0)


def moving_bodies(plant) -> list:
    """Every body that is not welded to the world (vehicles, their wheels, anything jointed)."""
    static = {b.index() for b in plant.GetBodiesWeldedTo(plant.world_body())}
    bodies = (plant.get_body(BodyIndex(i)) for i in range(plant.num_bodies()))
    return [b for b in bodies if b.index() not in static]


def footprint(samples_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half extents (x, y) of the sample points' bounding box in the body frame."""
    lo, hi = samples_B[:, :2].min(axis=0), samples_B[:, :2].max(axis=0)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def collision_ids(plant, body) -> list:
    """Collision geometries of a body and of every body welded to it (except the world)."""
    ids = []
    for b in plant.GetBodiesWeldedTo(body):
        if not is_world(plant, b):
            ids.extend(plant.GetCollisionGeometriesForBody(b))
    return ids


def body_label(plant, body, world_instance) -> str:
    """World links by their link name (far_wall), other models by their instance name."""
    if body.model_instance() == world_instance:
        return body.name()
    return plant.GetModelInstanceName(body.model_instance())


def static_body_poses(plant) -> dict:
    """FrameId -> X_WF of every body welded to the world (what never moves)."""
    plant_context = plant.CreateDefaultContext()
    poses = {}
    for b in plant.GetBodiesWeldedTo(plant.world_body()):
        fid = plant.GetBodyFrameIdIfExists(b.index())
        if fid is not None:
            poses[fid] = plant.EvalBodyPoseInWorld(plant_context, b)
    return poses


def static_bodies_with_geometry(plant) -> list:
    """Bodies welded to the world that have collision geometry (walls, poles, parked cars)."""
    return [
        b
        for b in plant.GetBodiesWeldedTo(plant.world_body())
        if plant.GetCollisionGeometriesForBody(b) and not is_world(plant, b)
    ]
