"""CollisionMonitor through its ports: on a plant of boxes (gaps against the analytic box-box
distance, contact with the relative speed), and wired by the builder into the blind corner."""

import math

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from lbdrake.builder import build
from lbdrake.scenario import Scenario
from lbdrake.sim.collision_monitor import CollisionMonitor, Contact

EGO_HALF = np.array([0.3, 0.225, 0.15])  # the rover's box
CAR_HALF = np.array([0.25, 0.12, 0.15])  # the RC car's box
WALL_HALF = np.array([0.1, 2.0, 0.5])  # welded to the world at WALL_X
WALL_X = 3.0


def _box_world():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    friction = CoulombFriction(0.8, 0.8)
    ids = {}
    bodies = {}
    for name, half in (("ego", EGO_HALF), ("car", CAR_HALF)):
        body = plant.AddRigidBody(name, SpatialInertia.SolidBoxWithMass(10.0, *(2 * half)))
        ids[name] = [plant.RegisterCollisionGeometry(body, RigidTransform(), Box(*(2 * half)), name, friction)]
        bodies[name] = body
    X_WWall = RigidTransform([WALL_X, 0.0, WALL_HALF[2]])
    ids["wall"] = [
        plant.RegisterCollisionGeometry(plant.world_body(), X_WWall, Box(*(2 * WALL_HALF)), "wall", friction)
    ]
    plant.Finalize()
    others = [("car", ids["car"], int(bodies["car"].index()), True), ("wall", ids["wall"], None, False)]
    monitor = builder.AddSystem(CollisionMonitor(ids["ego"], int(bodies["ego"].index()), others))
    builder.Connect(scene_graph.get_query_output_port(), monitor.GetInputPort("query"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(), monitor.GetInputPort("body_spatial_velocities"))
    diagram = builder.Build()
    return diagram, plant, monitor, bodies


def _place(ego_xy_yaw, car_xy_yaw, v_ego=(0.0, 0.0), v_car=(0.0, 0.0)):
    """Contact and gaps with both boxes standing on z = half height at (x, y, yaw)."""
    diagram, plant, monitor, bodies = _box_world()
    ctx = diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    for name, (x, y, yaw), v, half in (("ego", ego_xy_yaw, v_ego, EGO_HALF), ("car", car_xy_yaw, v_car, CAR_HALF)):
        plant.SetFreeBodyPose(pc, bodies[name], RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, half[2]]))
        plant.SetFreeBodySpatialVelocity(pc, bodies[name], SpatialVelocity(np.zeros(3), [v[0], v[1], 0.0]))
    mctx = monitor.GetMyContextFromRoot(ctx)
    return (monitor, Contact(monitor.GetOutputPort("contact").Eval(mctx)), monitor.GetOutputPort("gaps").Eval(mctx))


def _aligned_box_distance(c_a, half_a, c_b, half_b):
    """Distance between two axis-aligned boxes: the norm of the per-axis separations."""
    sep = np.maximum(np.abs(np.subtract(c_b, c_a)) - (np.asarray(half_a) + half_b), 0.0)
    return float(np.linalg.norm(sep))


def test_gaps_are_the_box_to_box_distances():
    monitor, contact, gaps = _place((0.0, 0.0, 0.0), (1.2, 0.9, 0.0))
    car, wall = monitor.other_names.index("car"), monitor.other_names.index("wall")
    assert contact.in_contact == 0.0 and contact.other == -1
    # Corner to corner: 0.65 m apart in x, 0.555 m in y.
    expected = _aligned_box_distance([0, 0, 0.15], EGO_HALF, [1.2, 0.9, 0.15], CAR_HALF)
    assert expected == pytest.approx(math.hypot(1.2 - 0.55, 0.9 - 0.345))
    assert gaps[car] == pytest.approx(expected, abs=1e-6)
    # Face to face with the wall (it spans the rover's width): along x only.
    assert gaps[wall] == pytest.approx(WALL_X - WALL_HALF[0] - EGO_HALF[0], abs=1e-6)
    # The car turned 45 degrees, a corner pointing at the rover's front face: its reach along x
    # is (half length + half width) / sqrt(2).
    _, _, gaps = _place((0.0, 0.0, 0.0), (1.5, 0.0, math.pi / 4))
    assert gaps[car] == pytest.approx(1.5 - EGO_HALF[0] - (CAR_HALF[0] + CAR_HALF[1]) / math.sqrt(2), abs=1e-6)


def test_contact_names_the_other_and_its_relative_speed():
    # Overlapping boxes, the rover at 1.2 m/s along x, the car at 3 m/s along -y (perpendicular).
    monitor, contact, gaps = _place((0.0, 0.0, 0.0), (0.5, 0.3, 0.0), v_ego=(1.2, 0.0), v_car=(0.0, -3.0))
    assert contact.in_contact == 1.0 and monitor.other_names[int(contact.other)] == "car"
    assert contact.relative_speed_mps == pytest.approx(math.hypot(1.2, 3.0), rel=1e-9)
    # Signed distance when overlapping: minus the smaller overlap (x: 0.55 - 0.5, y: 0.345 - 0.3).
    assert gaps[monitor.other_names.index("car")] == pytest.approx(-0.045, abs=1e-6)
    # Into the static wall: the rover's own speed.
    monitor, contact, _ = _place((WALL_X - 0.35, 0.0, 0.0), (-3.0, 0.0, 0.0), v_ego=(0.8, 0.1))
    assert contact.in_contact == 1.0 and monitor.other_names[int(contact.other)] == "wall"
    assert contact.relative_speed_mps == pytest.approx(math.hypot(0.8, 0.1), rel=1e-9)


# -- as the builder wires it into the blind corner -----------------------------------------------


def _monitor_at(ego_xy, rc_xy):
    built = build(Scenario())
    ctx = built.diagram.CreateDefaultContext()
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.ego.joint.set_pose(pc, list(ego_xy), 0.0)
    built.ego.joint.set_translational_velocity(pc, [1.2, 0.0])
    built.agents[0].joint.set_pose(pc, list(rc_xy), -math.pi / 2)
    built.agents[0].joint.set_translational_velocity(pc, [0.0, -3.0])
    mctx = built.monitor.GetMyContextFromRoot(ctx)
    return (
        built,
        Contact(built.monitor.GetOutputPort("contact").Eval(mctx)),
        built.monitor.GetOutputPort("gaps").Eval(mctx),
    )


def test_monitor_reports_gap_and_contact_with_relative_speed():
    built, contact, gaps = _monitor_at((0.0, 0.0), (1.75, 2.0))
    rc = built.monitor.other_names.index("rc_car")
    assert contact.in_contact == 0.0
    # Rover front face at y in [-0.225, 0.225], x = 0.3; RC car corner at (1.65, 1.775).
    assert gaps[rc] == pytest.approx(math.hypot(1.65 - 0.3, 1.775 - 0.225), abs=1e-3)
    wall = built.monitor.other_names.index("inside_corner_wall_along_rover_road")
    assert gaps[wall] == pytest.approx(0.75 - 0.225, abs=1e-6)
    built, contact, _ = _monitor_at((1.5, 0.0), (1.75, 0.3))
    assert contact.in_contact == 1.0 and built.monitor.other_names[int(contact.other)] == "rc_car"
    assert contact.relative_speed_mps == pytest.approx(math.hypot(1.2, 3.0), rel=1e-6)
