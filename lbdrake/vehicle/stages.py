"""Build stage 1: the world and the vehicles. Loads the world, the rover, the agents and the
static objects into a discrete MultibodyPlant (vehicles on PlanarJoints: x, y, yaw), adds each
vehicle's force model (``VehicleForces``) and each agent's ``PathDriver``."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import PlanarJoint
from pydrake.systems.primitives import MatrixGain, Multiplexer

from lbdrake.control.path import Path
from lbdrake.geometry.bodies import body_samples, footprint, is_world, static_body_poses
from lbdrake.geometry.camera_scene import CameraScene
from lbdrake.geometry.scene_raycaster import SceneRaycaster
from lbdrake.paths import add_lbdrake_package, resolve_model_uri
from lbdrake.vehicle.path_driver import PathDriver, PathDriverConfig, SpeedProfile
from lbdrake.vehicle.vehicle_forces import VehicleForces
from lbdrake.worlds.junction import GENERATED_WORLD, world_file

FOAM_BLOCK_MODEL = "package://lbdrake/rc_car_foam_block.sdf"


@dc.dataclass
class Vehicle:
    name: str
    instance: object
    body: object
    joint: PlanarJoint
    path: Path
    forces: VehicleForces
    start_xy_yaw: tuple[float, float, float]
    start_speed: float
    half_length: float
    half_width: float
    height: float = 0.5
    rear_length: float = 0.0  # body origin to the rear

    def set_initial_conditions(self, plant, root_context) -> None:
        """At its start pose and speed, its actuators in steady state."""
        plant_context = plant.GetMyMutableContextFromRoot(root_context)
        x, y, yaw = self.start_xy_yaw
        self.joint.set_pose(plant_context, [x, y], yaw)
        self.joint.set_translational_velocity(
            plant_context, [self.start_speed * math.cos(yaw), self.start_speed * math.sin(yaw)]
        )
        self.joint.set_angular_velocity(plant_context, 0.0)
        self.forces.set_initial_actuator(self.forces.GetMyMutableContextFromRoot(root_context))


@dc.dataclass
class World:
    """What the later stages wire to: the plant and scene graph, the rover and the agents."""

    plant: MultibodyPlant
    scene_graph: object
    world_instance: object
    ego: Vehicle
    agents: list[Vehicle]
    static_poses: dict  # FrameId -> X_WF of every body welded to the world
    _raycasters: dict = dc.field(default_factory=dict)
    _camera_scene: CameraScene | None = None

    @property
    def inspector(self):
        return self.scene_graph.model_inspector()

    @property
    def ego_frame(self):
        return self.plant.GetBodyFrameIdOrThrow(self.ego.body.index())

    @property
    def vehicles(self) -> list[Vehicle]:
        return [self.ego] + self.agents

    def camera_scene(self, builder) -> CameraScene:
        """The scene graph the cameras render from (geometry/camera_scene.py), made on first use:
        the later stages add cameras after the world's geometry is all in."""
        if self._camera_scene is None:
            self._camera_scene = CameraScene(builder, self.plant, self.scene_graph, self.static_poses)
        return self._camera_scene

    def raycaster(self, onboard: bool) -> SceneRaycaster:
        """The scene mirrored for ray casting: ``onboard`` leaves out the rover's own bodies (what
        its sensors see); otherwise everything static (what a fixed sensor sees). Built once."""
        if onboard not in self._raycasters:
            exclude = (
                [self.plant.GetBodyFrameIdOrThrow(b.index()) for b in self.plant.GetBodiesWeldedTo(self.ego.body)]
                if onboard
                else []
            )
            self._raycasters[onboard] = SceneRaycaster(self.inspector, self.static_poses, exclude_frames=exclude)
        return self._raycasters[onboard]


@dc.dataclass(frozen=True)
class VehicleSpec:
    """One vehicle as the world stage loads it (the rover or an agent)."""

    name: str
    model: str
    path: list
    start_s_m: float  # arc length of its front along the path
    speed_mps: float
    dynamics: object  # VehicleDynamicsConfig
    foam_block: bool = False
    profile: SpeedProfile = dc.field(default_factory=SpeedProfile)  # agents only


def add_world_and_vehicles(
    builder,
    world_uri: str,
    ego: VehicleSpec,
    agents: list[VehicleSpec],
    static_objects,
    friction_mu: float,
    plant_time_step_s: float,
    junction=None,
) -> World:
    """``world_uri`` "junction": the world generated from ``junction`` (a JunctionConfig)."""
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=plant_time_step_s)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    parser = Parser(plant)
    # One model file may serve several agents or objects: each is renamed to its scenario name.
    parser.SetAutoRenaming(True)
    add_lbdrake_package(parser.package_map())

    def load(uri: str, name: str):
        (instance,) = parser.AddModels(str(resolve_model_uri(uri)))
        plant.RenameModelInstance(instance, name)
        return instance

    world_instance = load(world_uri if world_uri != GENERATED_WORLD else str(world_file(junction)), "world_scene")
    loaded = [_load_vehicle(plant, load, spec) for spec in [ego] + list(agents)]
    for spec, (_, body, _) in zip(agents, loaded[1:]):
        if spec.foam_block:
            foam = load(FOAM_BLOCK_MODEL, f"{spec.name}_foam_block")
            plant.WeldFrames(body.body_frame(), plant.GetBodyByName("foam", foam).body_frame())
    for obj in static_objects:
        body = plant.GetBodyByName("body", load(obj.model, obj.name))
        x, y, yaw_deg = obj.pose
        plant.WeldFrames(
            plant.world_frame(),
            body.body_frame(),
            RigidTransform(RotationMatrix.MakeZRotation(math.radians(yaw_deg)), [x, y, 0.0]),
        )
    plant.Finalize()
    vehicles = [
        _add_dynamics(builder, plant, scene_graph, spec, parts, friction_mu, plant_time_step_s)
        for spec, parts in zip([ego] + list(agents), loaded)
    ]
    _connect_forces(builder, plant, vehicles)
    for spec, v in zip(agents, vehicles[1:]):
        _add_driver(builder, plant, spec, v)
    return World(plant, scene_graph, world_instance, vehicles[0], vehicles[1:], static_body_poses(plant))


def _load_vehicle(plant, load, spec: VehicleSpec):
    """The vehicle's model on a PlanarJoint to the world: (instance, body, joint)."""
    instance = load(spec.model, spec.name)
    body = plant.GetBodyByName("body", instance)
    joint = plant.AddJoint(PlanarJoint(f"{spec.name}_planar", plant.world_frame(), body.body_frame()))
    return instance, body, joint


def _add_dynamics(builder, plant, scene_graph, spec: VehicleSpec, parts, friction_mu, plant_time_step_s) -> Vehicle:
    instance, body, joint = parts
    mass = sum(b.default_mass() for b in plant.GetBodiesWeldedTo(body) if not is_world(plant, b))
    forces = builder.AddSystem(
        VehicleForces(spec.dynamics, mass, friction_mu, name=spec.name, plant_time_step_s=plant_time_step_s)
    )
    builder.Connect(plant.get_state_output_port(instance), forces.GetInputPort("state"))
    samples = body_samples(plant, scene_graph, body, 0.05)
    centre, half = footprint(samples)
    half_length = float(half[0] + centre[0])  # body origin to front
    path = Path(spec.path)
    start = start_pose(path, spec.start_s_m, half_length)
    start_speed = 0.0 if spec.profile.starts_at_rest else spec.speed_mps
    return Vehicle(
        spec.name,
        instance,
        body,
        joint,
        path,
        forces,
        start,
        start_speed,
        half_length,
        float(half[1]),
        float(samples[:, 2].max()),
        float(half[0] - centre[0]),
    )


def start_pose(path: Path, start_s_front_m: float, front_m: float) -> tuple[float, float, float]:
    """(x, y, yaw) of a body whose front is at arc length ``start_s_front_m`` along ``path``,
    ``front_m`` ahead of its origin."""
    s_body = start_s_front_m - front_m
    p = path.point_at(s_body)
    return float(p[0]), float(p[1]), path.heading_at(s_body)


def _connect_forces(builder, plant, vehicles: list[Vehicle]) -> None:
    """Generalized forces of all vehicles -> the plant, in the plant's velocity order."""
    P = np.zeros((plant.num_velocities(), 3 * len(vehicles)))
    for k, v in enumerate(vehicles):
        P[v.joint.velocity_start() : v.joint.velocity_start() + 3, 3 * k : 3 * k + 3] = np.eye(3)
    mux = builder.AddSystem(Multiplexer([3] * len(vehicles)))
    mux.set_name("vehicle_forces_mux")
    to_plant = builder.AddSystem(MatrixGain(P))
    to_plant.set_name("vehicle_forces_to_plant")
    for k, v in enumerate(vehicles):
        builder.Connect(v.forces.GetOutputPort("generalized_force"), mux.get_input_port(k))
    builder.Connect(mux.get_output_port(), to_plant.get_input_port())
    builder.Connect(to_plant.get_output_port(), plant.get_applied_generalized_force_input_port())


def _add_driver(builder, plant, spec: VehicleSpec, v: Vehicle) -> None:
    """Agents drive their own paths, unaware of the rover."""
    driver = builder.AddSystem(
        PathDriver(
            v.path,
            PathDriverConfig(speed_mps=spec.speed_mps, profile=spec.profile),
            spec.dynamics.wheelbase_m,
            spec.dynamics.max_accel_mps2,
            name=v.name,
        )
    )
    builder.Connect(plant.get_state_output_port(v.instance), driver.GetInputPort("state"))
    builder.Connect(driver.GetOutputPort("command"), v.forces.GetInputPort("command"))
