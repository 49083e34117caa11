"""The small static world of the prior-map tests: a wall 4 m long (x), 0.2 m thick (y), 2 m high,
centred at (0, 3), on a 20 x 20 m ground tile 0.1 m thick with its top at z = 0; optionally a
mesh 5 m out along x."""

import numpy as np
from pydrake.geometry import Box, Mesh, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

WALL_SIZE, WALL_CENTRE = np.array([4.0, 0.2, 2.0]), np.array([0.0, 3.0, 1.0])
TILE_SIZE = np.array([20.0, 20.0, 0.1])
GREY = [0.5, 0.5, 0.5, 1.0]


def wall_and_tile_inspector(wall_centre=WALL_CENTRE, mesh_file=None):
    """The world's SceneGraph inspector. Visual geometry carries the perception role, which is
    what the map samples."""
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    world = plant.world_body()
    plant.RegisterVisualGeometry(world, RigidTransform(wall_centre), Box(*WALL_SIZE), "wall", GREY)
    plant.RegisterVisualGeometry(world, RigidTransform([0.0, 0.0, -TILE_SIZE[2] / 2]), Box(*TILE_SIZE), "tile", GREY)
    if mesh_file is not None:
        plant.RegisterVisualGeometry(world, RigidTransform([5.0, 0.0, 0.0]), Mesh(str(mesh_file), 1.0), "mesh", GREY)
    plant.Finalize()
    return scene_graph.model_inspector()
