"""Turns a Scenario into a Drake Diagram, applying its parts in order (hardware_sim style):
world and vehicles -> vehicle dynamics -> agent drivers -> perception -> controller -> monitors
-> logging -> visualization. Every system and exported port is named."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.geometry import GeometrySet, Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import BodyIndex, PlanarJoint
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, MatrixGain, Multiplexer, VectorLogSink

from lbdrake.control.collision_aware_controller import CollisionAwareController, EgoGeometry
from lbdrake.control.path import Path
from lbdrake.geometry.scene_raycaster import SceneRaycaster
from lbdrake.paths import add_lbdrake_package, resolve_model_uri
from lbdrake.estimation.body_pose import BodyPose7
from lbdrake.perception.deskew import Deskew
from lbdrake.perception.lidar_stereo_fusion import FusionConfig, LidarStereoFusion
from lbdrake.perception.obstacle_detector import ObstacleDetector
from lbdrake.perception.obstacle_merger import ObstacleMerger
from lbdrake.comms.v2i_link import V2iLink
from lbdrake.perception.camera_detector import CameraDetector
from lbdrake.perception.occlusion_monitor import (CameraCoverage, LidarCoverage, OcclusionMonitor,
                                                  fixed_sensor_visible_lengths)
from lbdrake.geometry.shapes import shape_samples
from lbdrake.perception.camera_calibration import calibrate, calibration_placements
from lbdrake.perception.oracle import OraclePerception, OracleTarget
from lbdrake.sensors.infrastructure_camera import add_infrastructure_camera, camera_pose, check_sees_junction
from lbdrake.sensors.lidar import Lidar
from lbdrake.sensors.stereo_camera import add_stereo_camera
from lbdrake.estimation.body_pose import BodyPose
from lbdrake.estimation.ekf import Ekf
from lbdrake.estimation.scan_matcher import ScanMatcher
from lbdrake.mapping.prior_map import PriorMap, build_prior_map
from lbdrake.errors import ScenarioError
from lbdrake.scenario import Scenario
from lbdrake.sensors.gnss import Gnss
from lbdrake.sensors.imu import Imu
from lbdrake.sim.collision_monitor import CollisionMonitor
from lbdrake.sim.detection_recorder import DetectionRecorder
from lbdrake.vehicle.path_driver import PathDriver, PathDriverConfig
from lbdrake.vehicle.vehicle_forces import VehicleForces, stopping_distance
from lbdrake.viz.meshcat_scene import (ControllerVisualizer, LidarCloudRecorder, PerceptionVisualizer,
                                      draw_junction, draw_static_scene)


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
    rear_length: float = 0.0       # body origin to the rear


@dc.dataclass
class Localization:
    imu: Imu
    gnss: Gnss | None
    deskew: Deskew
    matcher: ScanMatcher
    ekf: Ekf
    prior_map: PriorMap
    truth_pose: object


@dc.dataclass
class BuiltScenario:
    scenario: Scenario
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: object
    ego: Vehicle
    agents: list[Vehicle]
    controller: CollisionAwareController
    perception: OraclePerception
    monitor: CollisionMonitor
    loggers: dict
    visualizer: MeshcatVisualizer | None
    meshcat: Meshcat | None
    lidars: list
    detector: object | None
    # Ground-truth footprints of static bodies: (name, centre_xy, yaw, half_extents), to name
    # what a sensor-based obstacle was (metrics only).
    static_footprints: list = dc.field(default_factory=list)
    localization: Localization | None = None
    # First time each sensor channel reported each agent (sensor perception only).
    detections: DetectionRecorder | None = None


    def set_initial_conditions(self, root_context) -> None:
        """Places every vehicle at its start, at its start speed, actuators in steady state."""
        plant_context = self.plant.GetMyMutableContextFromRoot(root_context)
        for v in [self.ego] + self.agents:
            x, y, yaw = v.start_xy_yaw
            v.joint.set_pose(plant_context, [x, y], yaw)
            v.joint.set_translational_velocity(plant_context, [v.start_speed * math.cos(yaw),
                                                               v.start_speed * math.sin(yaw)])
            v.joint.set_angular_velocity(plant_context, 0.0)
            v.forces.set_initial_actuator(v.forces.GetMyMutableContextFromRoot(root_context))


def _add_localization(builder, s: Scenario, plant, scene_graph, ego: Vehicle, lidar: Lidar,
                      static_poses: dict, inspector) -> Localization:
    """IMU, GNSS, deskew -> scan matcher against the prior map -> EKF (seeds 000, 002, 003)."""
    body_index = int(ego.body.index())
    prior = build_prior_map(inspector, static_poses, s.prior_map)
    lo, hi = prior.bounds
    for k, p in enumerate(ego.path.points):
        if not prior.covers(p, margin=1.0):
            raise ScenarioError(f"field 'prior_map': the map ({lo[0]:.1f}..{hi[0]:.1f}, {lo[1]:.1f}.."
                                f"{hi[1]:.1f} m) does not cover the rover's path point "
                                f"[{p[0]:.1f}, {p[1]:.1f}]")
    imu = builder.AddSystem(Imu(s.ego.imu, body_index, seed=s.seed))
    for port in ("body_poses", "body_spatial_velocities", "body_spatial_accelerations"):
        builder.Connect(plant.GetOutputPort(port), imu.GetInputPort(port))
    gnss = None
    if s.gnss.enabled:
        gnss = builder.AddSystem(Gnss(s.gnss, body_index, seed=s.seed))
        builder.Connect(plant.get_body_poses_output_port(), gnss.GetInputPort("body_poses"))
    x, y, yaw = ego.start_xy_yaw
    X_WB0 = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])
    v0 = [ego.start_speed * math.cos(yaw), ego.start_speed * math.sin(yaw), 0.0]
    d = s.ego.dynamics
    rear_axle_B = (-(d.wheelbase_m - d.cg_to_front_axle_m), 0.0, 0.0)
    ekf = builder.AddSystem(Ekf(s.ekf, s.ego.imu.grade, s.ego.imu.rate_hz, X_WB0, v0,
                                imu_noise_scale=s.ego.imu.noise_scale, nonholonomic_point_B=rear_axle_B))
    builder.Connect(imu.GetOutputPort("measurement"), ekf.GetInputPort("imu"))
    if gnss is not None:
        builder.Connect(gnss.GetOutputPort("fix"), ekf.GetInputPort("gnss"))
    else:
        no_fix = builder.AddSystem(ConstantVectorSource([0, 0, 0, 0, 1, 1, -1.0]))
        no_fix.set_name("no_gnss")
        builder.Connect(no_fix.get_output_port(), ekf.GetInputPort("gnss"))
    deskew = builder.AddSystem(Deskew(lidar.X_BS, name=f"{lidar.get_name()}_deskew"))
    builder.Connect(lidar.GetOutputPort("scan"), deskew.GetInputPort("scan"))
    builder.Connect(ekf.GetOutputPort("ego_state"), deskew.GetInputPort("ego_state"))
    period = 1.0 / lidar.spec.rotation_rate_hz
    matcher = builder.AddSystem(ScanMatcher(s.scan_matcher, prior, lidar.X_BS, period,
                                            offset_s=period / lidar.pattern.slices + 1e-3))
    builder.Connect(deskew.GetOutputPort("scan"), matcher.GetInputPort("scan"))
    builder.Connect(ekf.GetOutputPort("pose"), matcher.GetInputPort("guess"))
    builder.Connect(matcher.GetOutputPort("measurement"), ekf.GetInputPort("scan_pose"))
    builder.Connect(matcher.GetOutputPort("covariance"), ekf.GetInputPort("scan_covariance"))
    truth = builder.AddSystem(BodyPose(body_index))
    builder.Connect(plant.get_body_poses_output_port(), truth.get_input_port())
    return Localization(imu, gnss, deskew, matcher, ekf, prior, truth)


def _body_samples(plant, scene_graph, body, spacing: float) -> np.ndarray:
    """Surface sample points of a body's collision shapes (and of bodies welded to it, except the
    world), in the body frame."""
    inspector = scene_graph.model_inspector()
    ctx = plant.CreateDefaultContext()
    bodies = [b for b in plant.GetBodiesWeldedTo(body) if not _is_world(plant, b)]
    if any(_is_world(plant, b) for b in plant.GetBodiesWeldedTo(body)):
        bodies = [body]          # static bodies: only their own shapes
    samples = []
    for b in bodies:
        X_BBi = plant.CalcRelativeTransform(ctx, body.body_frame(), b.body_frame())
        for gid in plant.GetCollisionGeometriesForBody(b):
            samples.append(shape_samples(inspector.GetShape(gid), X_BBi @ inspector.GetPoseInFrame(gid), spacing))
    return np.concatenate(samples)


def _footprint(samples_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half extents (x, y) of the sample points' bounding box in the body frame."""
    lo, hi = samples_B[:, :2].min(axis=0), samples_B[:, :2].max(axis=0)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def _is_world(plant, body) -> bool:
    return body.index() == plant.world_body().index()


def _start_pose(path: Path, start_s_front: float, half_length: float) -> tuple[float, float, float]:
    s_body = start_s_front - half_length
    p = path.point_at(s_body)
    return float(p[0]), float(p[1]), path.heading_at(s_body)


def build(scenario: Scenario, meshcat: Meshcat | None = None) -> BuiltScenario:
    s = scenario
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=s.simulation.plant_time_step_s)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())

    def load(uri: str, name: str):
        (instance,) = parser.AddModels(str(resolve_model_uri(uri)))
        plant.RenameModelInstance(instance, name)
        return instance

    world_instance = load(s.world, "world_scene")
    # Vehicles move in the plane on PlanarJoints (x, y, yaw) to the world.
    vehicle_specs = [(s.ego.name, s.ego.model, s.ego.path, s.ego.start_s_m, s.ego.cruise_speed_mps)]
    vehicle_specs += [(a.name, a.model, a.path, a.start_s_m, a.speed_mps) for a in s.agents]
    loaded = []
    for name, model, path_pts, start_s, speed in vehicle_specs:
        instance = load(model, name)
        body = plant.GetBodyByName("body", instance)
        joint = plant.AddJoint(PlanarJoint(f"{name}_planar", plant.world_frame(), body.body_frame()))
        loaded.append((name, instance, body, joint, Path(path_pts), start_s, speed))
    for agent, (_, _, body, *_rest) in zip(s.agents, loaded[1:]):
        if agent.foam_block:
            foam = load("package://lbdrake/rc_car_foam_block.sdf", f"{agent.name}_foam_block")
            plant.WeldFrames(body.body_frame(), plant.GetBodyByName("foam", foam).body_frame())
    static_bodies = []
    for obj in s.static_objects:
        instance = load(obj.model, obj.name)
        body = plant.GetBodyByName("body", instance)
        x, y, yaw_deg = obj.pose
        plant.WeldFrames(plant.world_frame(), body.body_frame(),
                         RigidTransform(RotationMatrix.MakeZRotation(math.radians(yaw_deg)), [x, y, 0.0]))
        static_bodies.append(body)
    plant.Finalize()

    # --- vehicle dynamics --------------------------------------------------------------------
    dynamics = [s.ego.dynamics] + [a.dynamics for a in s.agents]
    vehicles: list[Vehicle] = []
    for (name, instance, body, joint, path, start_s, speed), dyn in zip(loaded, dynamics):
        mass = sum(b.default_mass() for b in plant.GetBodiesWeldedTo(body) if not _is_world(plant, b))
        forces = builder.AddSystem(VehicleForces(dyn, mass, s.friction_mu, name=name,
                                                 plant_time_step_s=s.simulation.plant_time_step_s))
        builder.Connect(plant.get_state_output_port(instance), forces.get_input_port(1))
        samples = _body_samples(plant, scene_graph, body, 0.05)
        centre, half = _footprint(samples)
        half_length = float(half[0] + centre[0])   # body origin to front
        vehicles.append(Vehicle(name, instance, body, joint, path, forces,
                                _start_pose(path, start_s, half_length), speed,
                                half_length, float(half[1]), float(samples[:, 2].max()),
                                float(half[0] - centre[0])))
    # Generalized forces of all vehicles -> the plant, in the plant's velocity order.
    nv = plant.num_velocities()
    P = np.zeros((nv, 3 * len(vehicles)))
    for k, v in enumerate(vehicles):
        P[v.joint.velocity_start():v.joint.velocity_start() + 3, 3 * k:3 * k + 3] = np.eye(3)
    mux = builder.AddSystem(Multiplexer([3] * len(vehicles)))
    mux.set_name("vehicle_forces_mux")
    to_plant = builder.AddSystem(MatrixGain(P))
    to_plant.set_name("vehicle_forces_to_plant")
    for k, v in enumerate(vehicles):
        builder.Connect(v.forces.GetOutputPort("generalized_force"), mux.get_input_port(k))
    builder.Connect(mux.get_output_port(), to_plant.get_input_port())
    builder.Connect(to_plant.get_output_port(), plant.get_applied_generalized_force_input_port())
    ego, agents = vehicles[0], vehicles[1:]

    # --- agents drive their own paths --------------------------------------------------------
    for agent_cfg, v in zip(s.agents, agents):
        driver = builder.AddSystem(PathDriver(v.path, PathDriverConfig(speed_mps=agent_cfg.speed_mps),
                                              agent_cfg.dynamics.wheelbase_m,
                                              agent_cfg.dynamics.max_accel_mps2, name=v.name))
        builder.Connect(plant.get_state_output_port(v.instance), driver.get_input_port())
        builder.Connect(driver.get_output_port(), v.forces.GetInputPort("command"))

    # --- perception (oracle reference) -------------------------------------------------------
    inspector = scene_graph.model_inspector()
    plant_context = plant.CreateDefaultContext()
    static_poses = {}
    for b in plant.GetBodiesWeldedTo(plant.world_body()):
        fid = plant.GetBodyFrameIdIfExists(b.index())
        if fid is not None:
            static_poses[fid] = plant.EvalBodyPoseInWorld(plant_context, b)
    ego_frames = [plant.GetBodyFrameIdOrThrow(b.index()) for b in plant.GetBodiesWeldedTo(ego.body)]
    raycaster_onboard = SceneRaycaster(inspector, static_poses, exclude_frames=ego_frames)
    targets = []
    for b in plant.GetBodiesWeldedTo(plant.world_body()):
        gids = plant.GetCollisionGeometriesForBody(b)
        if not gids or _is_world(plant, b):
            continue
        targets.append(_target(plant, scene_graph, b, len(targets), static=True,
                               spacing=s.oracle.sample_spacing_m, name=_label(plant, b, world_instance)))
    for v in agents:
        # Agents are small: sample them finely enough to resolve the lidar's rings on them.
        targets.append(_target(plant, scene_graph, v.body, len(targets), static=False,
                               spacing=min(s.oracle.sample_spacing_m, 0.03), name=v.name))
    connected = s.policy in ("connected", "connected_cautious")
    first_lidar = s.ego.lidars[0]
    spec = first_lidar.resolved()
    raycaster_camera = SceneRaycaster(inspector, static_poses) if connected else None
    ego_frame = plant.GetBodyFrameIdOrThrow(ego.body.index())
    # The oracle always runs: with sensor perception its channels only tell the metrics what
    # the lidar and the pole camera could have seen (first observable), they report nothing.
    perception = builder.AddSystem(OraclePerception(
        s.oracle, raycaster_onboard, targets, ego_frame, first_lidar.mount.transform(),
        beam_elevations_deg=spec.elevations_deg, lidar_range_m=spec.max_range_m,
        camera=s.infrastructure_camera if connected else None, raycaster_camera=raycaster_camera,
        # The camera channel's delay here is its processing only: the V2I link adds its own.
        camera_latency_s=0.0, report_onboard=s.perception_source == "oracle"))
    builder.Connect(scene_graph.get_query_output_port(), perception.GetInputPort("query"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    perception.GetInputPort("body_spatial_velocities"))

    # --- sensors -----------------------------------------------------------------------------
    truth_state = plant.get_state_output_port(ego.instance)
    lidars = []
    # The oracle reference on ground truth reads no lidar: it is simulated only when shown (or
    # asked for), which makes sweeps on the reference ~15 % cheaper and changes no result.
    lidar_needed = (s.perception_source == "sensors" or s.localization != "ground_truth"
                    or s.simulation.always_simulate_lidar
                    or (meshcat is not None and s.visualization.show_lidar))
    for i, cfg in enumerate(s.ego.lidars if lidar_needed else ()):
        lidar = builder.AddSystem(Lidar(cfg, raycaster_onboard, ego_frame, seed=s.seed, index=i,
                                        reflectivity=s.surface_reflectivity,
                                        default_reflectivity=s.default_reflectivity))
        builder.Connect(scene_graph.get_query_output_port(), lidar.GetInputPort("query"))
        lidars.append(lidar)
    # --- localization: ground truth, or IMU + lidar scan matching (+ GNSS) in the EKF --------
    loc = None
    if s.localization in ("ekf", "ekf_passive"):
        loc = _add_localization(builder, s, plant, scene_graph, ego, lidars[0], static_poses, inspector)
    if s.localization == "ekf":
        ego_state = loc.ekf.GetOutputPort("ego_state")
        deskewer = loc.deskew
    else:
        ego_state = truth_state
        deskewer = None
    obstacles_port = perception.GetOutputPort("obstacles")
    detector = detections = None
    v2i = camera_detector = pole_camera = None
    stereo_points = stereo = None
    if s.perception_source == "sensors":
        if deskewer is None:
            deskewer = builder.AddSystem(Deskew(lidars[0].X_BS, name=f"{first_lidar.name}_deskew"))
            builder.Connect(lidars[0].GetOutputPort("scan"), deskewer.GetInputPort("scan"))
            builder.Connect(ego_state, deskewer.GetInputPort("ego_state"))
        detector = builder.AddSystem(ObstacleDetector(s.obstacle_detector, lidars[0].X_BS,
                                                      rate_hz=lidars[0].spec.rotation_rate_hz))
        detector_input = deskewer.GetOutputPort("scan")
        if s.ego.stereo.enabled:
            # Seed 000: lidar + binocular camera; stereo sees what falls under the lidar's beams.
            pose7 = builder.AddSystem(BodyPose7(int(ego.body.index())))
            builder.Connect(plant.get_body_poses_output_port(), pose7.get_input_port())
            _, _, stereo = add_stereo_camera(builder, scene_graph, s.ego.stereo, ego_frame, s.seed,
                                             pose_port=pose7.get_output_port())
            fusion = builder.AddSystem(LidarStereoFusion(FusionConfig(), s.ego.stereo,
                                                         lidars[0].X_BS.inverse() @ stereo.X_BC))
            builder.Connect(deskewer.GetOutputPort("scan"), fusion.GetInputPort("lidar_scan"))
            builder.Connect(stereo.GetOutputPort("points"), fusion.GetInputPort("stereo_points"))
            detector_input = fusion.GetOutputPort("points")
            stereo_points = stereo.GetOutputPort("points")
        builder.Connect(detector_input, detector.GetInputPort("scan"))
        builder.Connect(ego_state, detector.GetInputPort("ego_state"))
        channels = {"lidar": detector.GetOutputPort("obstacles")}
        if connected:
            # Pole camera -> OpenCV detection, homography, MLR, tracking -> V2I link -> rover.
            check_sees_junction(s.infrastructure_camera)
            pole_camera = add_infrastructure_camera(builder, scene_graph, s.infrastructure_camera)
            cam = s.infrastructure_camera
            camera_detector = builder.AddSystem(CameraDetector(cam.detector, cam.rate_hz, cam.brightness,
                                                               cam.noise_sigma, s.seed))
            builder.Connect(pole_camera.color_image_output_port(), camera_detector.GetInputPort("image"))
            v2i = builder.AddSystem(V2iLink(s.v2i, s.seed))
            builder.Connect(camera_detector.GetOutputPort("tracks"), v2i.GetInputPort("tracks"))
            channels["v2i"] = v2i.GetOutputPort("received")
        merger = builder.AddSystem(ObstacleMerger(list(channels)))
        for channel, port in channels.items():
            builder.Connect(port, merger.GetInputPort(f"obstacles_{channel}"))
        # Metrics: when each channel first reported each agent; the pole camera's own tracks
        # (before the link) give the time of first observation at the infrastructure.
        recorded = dict(channels)
        if camera_detector is not None:
            recorded["pole_camera"] = camera_detector.GetOutputPort("tracks")
        detections = builder.AddSystem(DetectionRecorder(
            list(recorded), [(int(v.body.index()), math.hypot(v.half_length, v.half_width)) for v in agents],
            int(ego.body.index()), rate_hz=s.controller.rate_hz))
        builder.Connect(plant.get_body_poses_output_port(), detections.GetInputPort("body_poses"))
        for channel, port in recorded.items():
            builder.Connect(port, detections.GetInputPort(f"obstacles_{channel}"))
        obstacles_port = merger.GetOutputPort("obstacles")
    elif connected:
        # The oracle reference: its camera channel travels over the same V2I link (latency,
        # loss, staleness for connected_cautious) as the pole camera's tracks do.
        v2i = builder.AddSystem(V2iLink(s.v2i, s.seed))
        builder.Connect(perception.GetOutputPort("camera_obstacles"), v2i.GetInputPort("tracks"))
        merger = builder.AddSystem(ObstacleMerger(["onboard", "v2i"]))
        builder.Connect(perception.GetOutputPort("obstacles"), merger.GetInputPort("obstacles_onboard"))
        builder.Connect(v2i.GetOutputPort("received"), merger.GetInputPort("obstacles_v2i"))
        obstacles_port = merger.GetOutputPort("obstacles")

    # --- occlusion-aware caution: how much of each hidden approach the rover sees -------------
    caution = {"onboard_cautious": "always", "connected_cautious": "when_v2i_stale"}.get(s.policy, "off")
    occlusion = None
    if caution != "off":
        if not s.occlusion_approaches:
            raise ScenarioError(f"field 'occlusion_approaches': policy '{s.policy}' needs the hidden "
                                f"approaches of the map (none given)")
        # What can vouch for a hidden lane: the lidar where enough rings cross a phantom, and
        # the stereo camera inside its frustum.
        coverages = [LidarCoverage(first_lidar.mount.transform(), np.radians(np.asarray(spec.elevations_deg, float)),
                                   s.obstacle_detector.ground_clearance_m, s.obstacle_detector.min_rings,
                                   min(spec.max_range_m, s.obstacle_detector.max_range_m))]
        if stereo is not None:
            st = s.ego.stereo
            coverages.append(CameraCoverage(stereo.X_BC, math.tan(math.radians(st.hfov_deg) / 2),
                                            math.tan(math.radians(st.vfov_deg) / 2), st.max_depth_m))
        occlusion = builder.AddSystem(OcclusionMonitor(s.occlusion_approaches, raycaster_onboard, ego_frame,
                                                       coverages, rate_hz=s.controller.rate_hz))
        builder.Connect(scene_graph.get_query_output_port(), occlusion.GetInputPort("query"))

    # --- controller --------------------------------------------------------------------------
    mu = s.friction_mu
    controller = builder.AddSystem(CollisionAwareController(
        s.controller, ego.path, s.ego.cruise_speed_mps,
        EgoGeometry(ego.half_length, ego.half_width, s.ego.dynamics.wheelbase_m, ego.height),
        max_decel_mps2=min(s.ego.dynamics.max_decel_mps2, mu * 9.81),
        max_accel_mps2=s.ego.dynamics.max_accel_mps2,
        stopping_distance=lambda v, d=s.ego.dynamics: stopping_distance(v, d, mu),
        caution=caution, conflict_points=[a.lane[0] for a in s.occlusion_approaches] if occlusion else (),
        response_time_s=s.ego.dynamics.dead_time_s + s.ego.dynamics.lag_time_constant_s
        + 1.0 / s.controller.rate_hz,
        camera_position=s.infrastructure_camera.position if connected else None,
        v2i_coverage_m=_pole_camera_lane_coverage(s, raycaster_camera) if caution == "when_v2i_stale" else ()))
    builder.Connect(ego_state, controller.GetInputPort("ego_state"))
    if occlusion is not None:
        builder.Connect(occlusion.GetOutputPort("visible_length"), controller.GetInputPort("visible_length"))
    if v2i is not None:
        builder.Connect(v2i.GetOutputPort("stats"), controller.GetInputPort("v2i_stats"))
    builder.Connect(obstacles_port, controller.GetInputPort("obstacles"))
    builder.Connect(controller.GetOutputPort("command"), ego.forces.GetInputPort("command"))

    # --- monitors ----------------------------------------------------------------------------
    others = []
    for v in agents:
        others.append((v.name, _collision_ids(plant, v.body), int(v.body.index()), True))
    for b in plant.GetBodiesWeldedTo(plant.world_body()):
        gids = plant.GetCollisionGeometriesForBody(b)
        if gids and not _is_world(plant, b):
            others.append((_label(plant, b, world_instance), gids, None, False))
    monitor = builder.AddSystem(CollisionMonitor(_collision_ids(plant, ego.body), int(ego.body.index()), others))
    builder.Connect(scene_graph.get_query_output_port(), monitor.GetInputPort("query"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    monitor.GetInputPort("body_spatial_velocities"))

    # --- logging -----------------------------------------------------------------------------
    period = 1.0 / s.simulation.log_rate_hz
    loggers = {}

    def log(name, port):
        sink = builder.AddSystem(VectorLogSink(port.size(), period))
        sink.set_name(f"log_{name}")
        builder.Connect(port, sink.get_input_port())
        loggers[name] = sink

    log("ego_state", truth_state)
    if loc is not None:
        log("ekf_pose", loc.ekf.GetOutputPort("pose"))
        log("ekf_ego_state", loc.ekf.GetOutputPort("ego_state"))
        log("ekf_innovation", loc.ekf.GetOutputPort("innovation"))
        log("ekf_covariance", loc.ekf.GetOutputPort("covariance"))
        log("ekf_state", loc.ekf.GetOutputPort("state"))
        log("scan_match", loc.matcher.GetOutputPort("measurement"))
        log("scan_match_diagnostics", loc.matcher.GetOutputPort("diagnostics"))
        log("truth_pose", loc.truth_pose.get_output_port())
        if loc.gnss is not None:
            log("gnss", loc.gnss.GetOutputPort("fix"))
    log("ego_actuator", ego.forces.GetOutputPort("actuator"))
    log("controller_status", controller.GetOutputPort("status"))
    log("controller_command", controller.GetOutputPort("command"))
    log("observable", perception.GetOutputPort("observable"))
    log("gaps", monitor.GetOutputPort("gaps"))
    if v2i is not None:
        log("v2i_stats", v2i.GetOutputPort("stats"))
    if occlusion is not None:
        log("visible_length", occlusion.GetOutputPort("visible_length"))
    for v in agents:
        log(f"{v.name}_state", plant.get_state_output_port(v.instance))

    # --- exported ports (for users wiring this diagram into something bigger) ---------------
    builder.ExportOutput(truth_state, "ego_state_truth")
    builder.ExportOutput(ego_state, "ego_state")
    builder.ExportOutput(obstacles_port, "obstacles")
    for lidar in lidars:
        builder.ExportOutput(lidar.GetOutputPort("scan"), f"{lidar.get_name()}_scan")
    builder.ExportOutput(controller.GetOutputPort("command"), "ego_command")
    builder.ExportOutput(controller.GetOutputPort("status"), "controller_status")
    builder.ExportOutput(monitor.GetOutputPort("contact"), "contact")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query")

    # --- visualization -----------------------------------------------------------------------
    visualizer = None
    if meshcat is not None:
        params = MeshcatVisualizerParams(publish_period=1.0 / s.visualization.publish_rate_hz,
                                         role=Role.kIllustration, prefix="scene")
        visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
        draw_static_scene(meshcat, s, [ego] + agents)
        draw_junction(meshcat, s)
        cv = builder.AddSystem(ControllerVisualizer(
            meshcat, 1.0 / s.visualization.publish_rate_hz, s.controller.horizon_s,
            approaches=s.occlusion_approaches if occlusion is not None else ()))
        builder.Connect(controller.GetOutputPort("status"), cv.GetInputPort("status"))
        builder.Connect(ego_state, cv.GetInputPort("ego_state"))
        builder.Connect(obstacles_port, cv.GetInputPort("obstacles"))
        if occlusion is not None:
            builder.Connect(occlusion.GetOutputPort("visible_length"), cv.GetInputPort("visible_length"))
        if s.visualization.show_perceived:
            pv = builder.AddSystem(PerceptionVisualizer(meshcat, 1.0 / s.visualization.publish_rate_hz))
            builder.Connect(obstacles_port, pv.get_input_port())
        if s.visualization.show_lidar:
            for cfg, lidar in zip(s.ego.lidars, lidars):
                rec = builder.AddSystem(LidarCloudRecorder(
                    meshcat, cfg.name, 1.0 / lidar.spec.rotation_rate_hz,
                    every=s.visualization.lidar_replay_every, colour_by=cfg.colour_by))
                builder.Connect(lidar.GetOutputPort("scan"), rec.get_input_port())
        if s.visualization.show_stereo and stereo_points is not None:
            rec = builder.AddSystem(LidarCloudRecorder(
                meshcat, s.ego.stereo.name, 1.0 / s.ego.stereo.rate_hz,
                every=s.visualization.lidar_replay_every, colour_by="intensity", point_size=0.03))
            builder.Connect(stereo_points, rec.get_input_port())

    diagram = builder.Build()
    diagram.set_name("lbdrake_" + s.policy)
    if camera_detector is not None:
        camera_detector.set_calibration(_calibrate_pole_camera(diagram, plant, scene_graph, s, pole_camera,
                                                               [ego] + agents))
    static_footprints = []
    for tgt in targets:
        if tgt.static:
            body = plant.get_body(BodyIndex(tgt.body_index))
            X_WB = plant.EvalBodyPoseInWorld(plant_context, body)
            c = X_WB @ np.array([*tgt.footprint_center_B, 0.0])
            yaw = math.atan2(X_WB.rotation().matrix()[1, 0], X_WB.rotation().matrix()[0, 0])
            static_footprints.append((tgt.name, (float(c[0]), float(c[1])), yaw, tgt.half_extents))
    return BuiltScenario(s, diagram, plant, scene_graph, ego, agents, controller, perception, monitor,
                         loggers, visualizer, meshcat, lidars, detector, static_footprints, loc, detections)


def _pole_camera_lane_coverage(s: Scenario, raycaster) -> list[float]:
    """How far along each hidden approach the pole camera sees (frustum, range, walls)."""
    cam = s.infrastructure_camera
    tan_h = math.tan(math.radians(cam.hfov_deg) / 2)
    coverage = CameraCoverage(camera_pose(cam), tan_h, tan_h * cam.height / cam.width, cam.max_range_m)
    return list(fixed_sensor_visible_lengths(s.occlusion_approaches, raycaster, [coverage]))


def _calibrate_pole_camera(diagram, plant, scene_graph, s: Scenario, pole_camera, vehicles):
    """Seed 003's set-up before the trials: background, grid homography, and the MLR fitted on
    the first agent (the RC car) placed along its own path where the camera sees it."""
    cam = s.infrastructure_camera
    placements, sample = [], None
    if len(vehicles) > 1:
        car = vehicles[1]
        centre_B, _ = _footprint(_body_samples(plant, scene_graph, car.body, 0.05))
        placements = calibration_placements(car.path, cam, s_from=min(0.0, s.agents[0].start_s_m - 1.0))
        sample = (car.joint, (float(centre_B[0]), float(centre_B[1])))
    return calibrate(diagram, pole_camera, plant, cam, cam.detector, [v.joint for v in vehicles],
                     placements, sample, s.seed)


def _label(plant, body, world_instance) -> str:
    """World links by their link name (far_wall), other models by their instance name."""
    if body.model_instance() == world_instance:
        return body.name()
    return plant.GetModelInstanceName(body.model_instance())


def _collision_ids(plant, body) -> list:
    ids = []
    for b in plant.GetBodiesWeldedTo(body):
        if not _is_world(plant, b):
            ids.extend(plant.GetCollisionGeometriesForBody(b))
    return ids


def _target(plant, scene_graph, body, idx, static, spacing, name=None) -> OracleTarget:
    p = _body_samples(plant, scene_graph, body, spacing)
    centre, half = _footprint(p)
    bodies = [body] if static else [b for b in plant.GetBodiesWeldedTo(body) if not _is_world(plant, b)]
    X_WB = plant.EvalBodyPoseInWorld(plant.CreateDefaultContext(), body) if static else RigidTransform()
    z = (X_WB @ p.T).T[:, 2] if static else p[:, 2]
    return OracleTarget(id=idx, name=name or body.name(), z_range=(float(z.min()), float(z.max())),
                        frame_id=plant.GetBodyFrameIdOrThrow(body.index()),
                        body_index=int(body.index()), samples_B=p,
                        footprint_center_B=(float(centre[0]), float(centre[1])),
                        half_extents=(float(half[0]), float(half[1])), static=static,
                        frame_ids=frozenset(plant.GetBodyFrameIdOrThrow(b.index()) for b in bodies))
