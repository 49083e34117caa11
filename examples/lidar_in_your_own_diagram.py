"""lbdrake's lidar in a Drake diagram of your own: no lbdrake scenario, world or vehicle.

A MultibodyPlant holds a 10 m x 8 m room (four walls and a floor, welded to the world) and a free
box with a VLP-16 on top; the lidar is added with ``lbdrake.sensors.lidar.add_lidar`` in a few
lines, the way Drake's ``ApplyCameraConfig`` adds a camera. The script simulates one revolution
and prints how far the lidar measured the nearest wall straight ahead, next to the true distance.

    python examples/lidar_in_your_own_diagram.py
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from lbdrake.sensors.lidar import LidarConfig, MountConfig, add_lidar

ROOM_X, ROOM_Y, WALL_H, WALL_T = 10.0, 8.0, 2.5, 0.2
CARRIER_AT = (1.0, 0.5)  # where the box carrying the lidar floats, x y (m)
LIDAR_HEIGHT = 1.0


def _add_box(plant, name, size, X_WB, body=None):
    body = body or plant.world_body()
    shape = Box(*size)
    plant.RegisterCollisionGeometry(body, X_WB, shape, name, CoulombFriction(0.8, 0.8))
    plant.RegisterVisualGeometry(body, X_WB, shape, name, [0.6, 0.6, 0.6, 1.0])  # also the perception role


def build_room_with_lidar(config: LidarConfig | None = None):
    """The diagram, its plant and the lidar block."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    hx, hy = ROOM_X / 2, ROOM_Y / 2
    _add_box(plant, "floor", (ROOM_X, ROOM_Y, 0.1), RigidTransform([0, 0, -0.05]))
    for name, size, xy in (
        ("wall_east", (WALL_T, ROOM_Y, WALL_H), (hx + WALL_T / 2, 0)),
        ("wall_west", (WALL_T, ROOM_Y, WALL_H), (-hx - WALL_T / 2, 0)),
        ("wall_north", (ROOM_X, WALL_T, WALL_H), (0, hy + WALL_T / 2)),
        ("wall_south", (ROOM_X, WALL_T, WALL_H), (0, -hy - WALL_T / 2)),
    ):
        _add_box(plant, name, size, RigidTransform([*xy, WALL_H / 2]))
    carrier = plant.AddRigidBody("carrier", SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidBox(0.3, 0.3, 0.3)))
    _add_box(plant, "carrier_box", (0.3, 0.3, 0.3), RigidTransform(), body=carrier)
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])  # it floats where we put it
    plant.Finalize()
    config = config or LidarConfig(
        name="vlp16",
        preset="VLP-16",
        range_noise=False,
        mount=MountConfig(xyz=[0.0, 0.0, 0.3], rpy_deg=[0.0, 0.0, 0.0]),
    )
    lidar = add_lidar(builder, plant, scene_graph, config, carrier, seed=1)
    diagram = builder.Build()
    return diagram, plant, carrier, lidar


def main() -> dict:
    diagram, plant, carrier, lidar = build_room_with_lidar()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant.SetFreeBodyPose(
        plant.GetMyMutableContextFromRoot(context), carrier, RigidTransform([*CARRIER_AT, LIDAR_HEIGHT - 0.3])
    )
    period = 1.0 / lidar.spec.rotation_rate_hz
    simulator.AdvanceTo(1.05 * period)  # one full revolution
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(context))
    # Straight ahead (+x, horizontal beams: ring of the +1 deg beam is nearest to level) the east
    # wall's inner face is at x = ROOM_X / 2.
    xyz = scan.xyz.astype(float)
    ahead = (np.abs(np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))) < 0.3) & (np.abs(xyz[:, 2]) < 0.1)
    measured = float(np.median(xyz[ahead, 0])) if np.any(ahead) else float("nan")
    expected = ROOM_X / 2 - CARRIER_AT[0]
    result = dict(
        points=len(scan), measured_ahead_m=measured, expected_ahead_m=expected, rings=int(len(np.unique(scan.ring)))
    )
    print(
        f"{result['points']} points on {result['rings']} rings; east wall ahead measured at "
        f"{measured:.3f} m, true {expected:.3f} m"
    )
    return result


if __name__ == "__main__":
    main()
