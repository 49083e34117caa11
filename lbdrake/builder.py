"""Turns a Scenario into a Drake Diagram by applying named stages in a fixed order (Drake's
hardware_sim / the manipulation course's station.py): world and vehicles -> the oracle
reference -> lidars -> localization -> onboard perception, infrastructure camera and link, their
channels merged -> occlusion monitor -> controller -> monitors and loggers -> Meshcat. Each stage lives in the package of its role
(``<role>/stages.py``), takes only its own configs and the ports earlier stages made, and names
every system it adds. A new sensor is its config, one stage function and one line in ``build``."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import Diagram, DiagramBuilder

from lbdrake.comms.stages import Infrastructure, add_infrastructure, calibrate_pole_camera
from lbdrake.control.collision_aware_controller import CollisionAwareController
from lbdrake.control.policy import Caution, Policy
from lbdrake.control.stages import ControllerInputs, add_controller, make_controller
from lbdrake.estimation.stages import Localization, LocalizationConfigs, LocalizationWiring, add_localization
from lbdrake.faults.injection import FaultInjector
from lbdrake.io.bag_recorder import BagConfig, BagRecorder
from lbdrake.io.stages import BagSources, add_bag_recorder, lidar_source, pole_camera_source, stereo_sources
from lbdrake.mapping.prior_map import build_prior_map
from lbdrake.messages import LidarScan
from lbdrake.perception.occlusion_monitor import pole_camera_lane_coverage
from lbdrake.perception.oracle import OraclePerception
from lbdrake.perception.pipeline_latency import channel_detection_s, onboard_detection_s, pole_camera_confirmation_s
from lbdrake.perception.stages import (
    OnboardPerception,
    add_occlusion_monitor,
    add_onboard_perception,
    add_oracle,
    merge_obstacle_channels,
)
from lbdrake.scenario import Scenario, register_packages
from lbdrake.sensors.lidar import add_lidar
from lbdrake.sim.collision_monitor import CollisionMonitor
from lbdrake.sim.detection_recorder import DetectionRecorder
from lbdrake.sim.stages import add_collision_monitor, add_detection_recorder, add_loggers
from lbdrake.vehicle.stages import Vehicle, VehicleSpec, World, add_world_and_vehicles
from lbdrake.viz.stages import VisualizedPorts, add_meshcat

__all__ = ["BuiltScenario", "Localization", "Vehicle", "build"]


# Where pydrake keeps a diagram's Python systems alive (an implementation detail; see release()).
_REF_CYCLE_PEERS = "_pydrake_internal_ref_cycle_peers"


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
    # The static scene mirrored for the pole camera's sight lines (connected policies).
    camera_raycaster: object | None = None
    world: World | None = None
    builder: DiagramBuilder | None = dc.field(default=None, repr=False)
    # The ROS 2 bag being recorded (build(bag=...)); close it when the run ends.
    bag: BagRecorder | None = None

    def release(self) -> None:
        """Lets Python free the diagram once nothing will use it again (a trial engine's worker
        runs hundreds): pydrake keeps every diagram that holds a Python LeafSystem alive for
        good through the ref-cycle peer sets it gives the builder, the diagram and each Python
        system (drake#22515, #23161; ~50 MB a sensor-stack trial). Clearing those sets breaks
        the cycles. Each Python system's own object may still be kept by its callbacks, which
        its C++ side holds, so its attributes are cleared too: what it kept (ray casters, maps,
        caches) goes with them. (They used to stay: an oracle trial's ray casters kept five Embree
        devices, each holding one of the process's 1,024 thread-local keys, and after ~200
        trials a worker had none left and crashed in Open3D.) Nothing of this scenario may be
        used afterwards."""
        holders, stack = [self.builder, self.diagram], [self.diagram]
        while stack:
            for system in stack.pop().GetSystems():
                holders.append(system)
                if hasattr(system, "GetSystems"):
                    stack.append(system)
        for h in holders:
            peers = getattr(h, "__dict__", {}).get(_REF_CYCLE_PEERS)
            if peers is not None:
                peers.clear()
            if not type(h).__module__.startswith("pydrake"):
                h.__dict__.clear()  # a Python system's attributes (see above)

    def set_initial_conditions(self, root_context) -> None:
        """Places every vehicle at its start, at its start speed, actuators in steady state."""
        for v in [self.ego] + self.agents:
            v.set_initial_conditions(self.plant, root_context)


@dc.dataclass
class _Wiring:
    """The ports and blocks the stages hand on to each other, filled in stage order."""

    lidars: list = dc.field(default_factory=list)
    scans: list = dc.field(default_factory=list)  # each lidar's scan as its readers get it (faults)
    faults: FaultInjector = dc.field(default_factory=FaultInjector)
    localization: LocalizationWiring | None = None
    onboard: OnboardPerception | None = None
    infrastructure: Infrastructure | None = None
    channels: dict = dc.field(default_factory=dict)  # perception channel -> ObstacleList port
    obstacles: object = None
    occlusion: object | None = None
    detections: DetectionRecorder | None = None


def _add_oracle(builder, world: World, s: Scenario, policy: Policy, camera_raycaster):
    """The oracle reference: ground-truth channels by the sight-line and beam rules (the
    obstacles with oracle perception; the metrics' first-observable times always)."""
    return add_oracle(
        builder,
        world,
        oracle_config(s),
        s.ego.lidars[0],
        s.infrastructure_camera if policy.connected else None,
        report_onboard=s.perception_source == "oracle",
        camera_raycaster=camera_raycaster,
        stereo=s.ego.stereo,
    )


def _add_controller(builder, world: World, s: Scenario, policy: Policy, camera_raycaster, w: _Wiring):
    return add_controller(
        builder,
        _make_controller(s, policy, world, camera_raycaster, w.occlusion.channel_names if w.occlusion else ()),
        ControllerInputs(
            w.localization.ego_state,
            w.obstacles,
            w.occlusion.GetOutputPort("visible_length") if w.occlusion else None,
            w.infrastructure.v2i.GetOutputPort("stats") if w.infrastructure else None,
            w.occlusion.GetOutputPort("channel_visible_length") if w.occlusion else None,
        ),
        world.ego,
    )


def _add_occlusion(builder, world: World, s: Scenario, policy: Policy, w: _Wiring):
    """The occlusion monitor, for the policies with caution. connected watches its link with
    caution as the fallback: only where the map has hidden approaches (the cautious policies
    require them)."""
    if policy.caution is Caution.OFF or (not s.occlusion_approaches and policy.caution is Caution.WHEN_V2I_LOST):
        return None
    return add_occlusion_monitor(
        builder,
        world,
        s.occlusion_approaches,
        s.ego.lidars[0],
        s.obstacle_detector,
        w.onboard.stereo if w.onboard else None,
        s.ego.stereo,
        s.controller.rate_hz,
        s.policy,
        scan=w.scans[0] if w.scans else None,
        stereo_points=w.onboard.stereo_points if w.onboard else None,
    )


def build(scenario: Scenario, meshcat: Meshcat | None = None, bag: BagConfig | None = None) -> BuiltScenario:
    # A sweep worker builds scenarios it did not load: their own packages are added here too.
    s, policy, builder = register_packages(scenario), Policy.of(scenario.policy), DiagramBuilder()
    w = _Wiring(faults=FaultInjector(tuple(s.faults), s.seed))
    world = _add_world(builder, s)
    camera_raycaster = world.raycaster(onboard=False) if policy.connected else None
    oracle = _add_oracle(builder, world, s, policy, camera_raycaster)
    w.lidars, w.scans = _add_lidars(builder, world, s, _lidar_needed(s, meshcat) or bag is not None, w.faults)
    w.localization = add_localization(
        builder,
        world,
        _localization_configs(s),
        w.lidars[0] if w.lidars else None,
        s.seed,
        scan=w.scans[0] if w.scans else None,
        faults=w.faults,
    )
    _add_perception_channels(builder, world, s, policy, oracle, w)
    w.occlusion = _add_occlusion(builder, world, s, policy, w)
    controller = _add_controller(builder, world, s, policy, camera_raycaster, w)
    monitor = add_collision_monitor(builder, world)
    loggers = add_loggers(builder, _logged_ports(world, w, controller, oracle, monitor), s.simulation.log_rate_hz)
    _export_ports(builder, world, w, controller, monitor)
    visualizer = _add_meshcat(builder, world, s, policy, meshcat, w, controller) if meshcat is not None else None
    recorder = add_bag_recorder(builder, bag, _bag_sources(builder, s, w, controller)) if bag is not None else None
    w.faults.check_all_placed()
    diagram = builder.Build()
    diagram.set_name("lbdrake_" + s.policy)
    if w.infrastructure is not None:
        calibrate_pole_camera(
            diagram, world, w.infrastructure, s.infrastructure_camera, [a.start_s_m for a in s.agents], s.seed
        )
    return BuiltScenario(
        s,
        diagram,
        world.plant,
        world.scene_graph,
        world.ego,
        world.agents,
        controller,
        oracle,
        monitor,
        loggers,
        visualizer,
        meshcat,
        w.lidars,
        w.onboard.detector if w.onboard else None,
        _static_footprints(world, oracle),
        w.localization.localization,
        w.detections,
        camera_raycaster,
        world,
        builder,
        recorder,
    )


# ---------------------------------------------------------------------------------------------
# What each stage reads from the scenario


def oracle_config(s: Scenario):
    """The oracle reference's config, its onboard pipeline resolved against the sensor stack's."""
    return s.oracle.resolved(s.ego.lidars[0].resolved().rotation_rate_hz, s.obstacle_detector)


def _add_world(builder, s: Scenario) -> World:
    ego = VehicleSpec(s.ego.name, s.ego.model, s.ego.path, s.ego.start_s_m, s.ego.cruise_speed_mps, s.ego.dynamics)
    agents = [
        VehicleSpec(a.name, a.model, a.path, a.start_s_m, a.speed_mps, a.dynamics, a.foam_block, a.profile)
        for a in s.agents
    ]
    return add_world_and_vehicles(
        builder,
        s.world,
        ego,
        agents,
        s.static_objects,
        s.friction_mu,
        s.simulation.plant_time_step_s,
        junction=s.junction,
    )


def _lidar_needed(s: Scenario, meshcat) -> bool:
    # The oracle reference on ground truth reads no lidar: it is simulated only when shown (or
    # asked for), which makes sweeps on the reference ~15 % cheaper and changes no result.
    return (
        s.perception_source == "sensors"
        or s.localization != "ground_truth"
        or s.simulation.always_simulate_lidar
        or (meshcat is not None and s.visualization.show_lidar)
    )


def _add_lidars(builder, world: World, s: Scenario, needed: bool, faults: FaultInjector) -> tuple[list, list]:
    """The lidars and their scan ports as their readers get them: the first lidar's (the one
    localization and perception read) through its faults."""
    lidars = [
        add_lidar(
            builder,
            world.plant,
            world.scene_graph,
            cfg,
            world.ego.body,
            seed=s.seed,
            index=i,
            reflectivity=s.surface_reflectivity,
            default_reflectivity=s.default_reflectivity,
            raycaster=world.raycaster(onboard=True),
        )
        for i, cfg in enumerate(s.ego.lidars if needed else ())
    ]
    scans = [lidar.GetOutputPort("scan") for lidar in lidars]
    if scans:
        scans[0] = faults.lidar_scan(builder, scans[0], LidarScan.empty(lidars[0].get_name()))
    return lidars, scans


def _localization_configs(s: Scenario) -> LocalizationConfigs:
    d = s.ego.dynamics
    return LocalizationConfigs(
        s.localization, s.ego.imu, s.gnss, s.prior_map, s.scan_matcher, s.ekf, d.wheelbase_m, d.cg_to_front_axle_m
    )


def _add_perception_channels(builder, world: World, s: Scenario, policy: Policy, oracle, w: _Wiring) -> None:
    """Onboard perception and the link: the obstacle channels the controller reads, merged."""
    if s.perception_source == "sensors":
        w.onboard = add_onboard_perception(
            builder,
            world,
            s.obstacle_detector,
            s.ego.stereo,
            w.lidars[0],
            w.localization.deskew,
            w.localization.ego_state,
            s.seed,
            prior_map=_prior_map(world, s, w),
            scan=w.scans[0],
            faults=w.faults,
        )
        w.channels["onboard"] = w.onboard.obstacles
        if policy.connected:
            w.infrastructure = add_infrastructure(
                builder, world, s.infrastructure_camera, s.v2i, s.seed, faults=w.faults
            )
            w.channels["v2i"] = w.infrastructure.received
        w.obstacles = merge_obstacle_channels(builder, w.channels)
    elif policy.connected:
        # The oracle reference: its camera channel travels over the same V2I link (latency,
        # loss, staleness for connected_cautious) as the pole camera's tracks do.
        w.infrastructure = add_infrastructure(
            builder,
            world,
            s.infrastructure_camera,
            s.v2i,
            s.seed,
            oracle_camera_obstacles=oracle.GetOutputPort("camera_obstacles"),
            faults=w.faults,
        )
        w.channels = {"onboard": oracle.GetOutputPort("obstacles"), "v2i": w.infrastructure.received}
        w.obstacles = merge_obstacle_channels(builder, w.channels)
    else:
        w.obstacles = oracle.GetOutputPort("obstacles")
    if s.perception_source == "sensors":
        # Metrics: when each channel first reported each agent; the pole camera's own tracks
        # (before the link) give the time of first observation at the infrastructure.
        recorded = dict(w.channels)
        if w.infrastructure is not None and w.infrastructure.camera_detector is not None:
            recorded["pole_camera"] = w.infrastructure.tracks  # as the camera side sends them (faults)
        w.detections = add_detection_recorder(builder, world, recorded, s.controller.rate_hz)


def _prior_map(world: World, s: Scenario, w: _Wiring):
    """The rover's map of the static world: localization's, or built (and cached) for perception."""
    if w.localization.localization is not None:
        return w.localization.localization.prior_map
    return build_prior_map(world.inspector, world.static_poses, s.prior_map)


def _make_controller(
    s: Scenario, policy: Policy, world: World, camera_raycaster, channels=()
) -> CollisionAwareController:
    """``channels``: the occlusion monitor's channel names, whose latencies the caution counts."""
    coverage = (
        pole_camera_lane_coverage(s.infrastructure_camera, s.occlusion_approaches, camera_raycaster)
        if policy.caution.uses_v2i
        else ()
    )
    # Remembered obstacles the lidar sees through are forgotten (free-space evidence).
    return make_controller(
        s.controller,
        world.ego,
        s.ego.cruise_speed_mps,
        s.ego.dynamics,
        s.friction_mu,
        policy,
        approaches=s.occlusion_approaches,
        camera_position=s.infrastructure_camera.position,
        v2i_coverage_m=coverage,
        sensor_positions_B={"lidar": list(s.ego.lidars[0].mount.xyz)},
        camera_point_height_frac=_camera_point_height_frac(s),
        detection_latency_s=onboard_detection_s(s),
        camera_confirmation_s=pole_camera_confirmation_s(s),
        channel_detection_s=channel_detection_s(s, channels),
    )


def _camera_point_height_frac(s: Scenario) -> float:
    """Where up a body the pole camera's ground point is taken: the detector's image box centre
    is at half its height, its bottom centre (and the oracle's footprint) on the ground."""
    if s.perception_source == "sensors" and s.infrastructure_camera.detector.image_point == "box_centre":
        return 0.5
    return 0.0


def _logged_ports(world: World, w: _Wiring, controller, oracle, monitor) -> dict:
    ports = {"ego_state": w.localization.truth_state}
    loc = w.localization.localization
    if loc is not None:
        ports.update(
            ekf_pose=loc.ekf.GetOutputPort("pose"),
            ekf_ego_state=loc.ekf.GetOutputPort("ego_state"),
            ekf_innovation=loc.ekf.GetOutputPort("innovation"),
            ekf_covariance=loc.ekf.GetOutputPort("covariance"),
            ekf_state=loc.ekf.GetOutputPort("state"),
            scan_match=loc.matcher.GetOutputPort("measurement"),
            scan_match_diagnostics=loc.matcher.GetOutputPort("diagnostics"),
            truth_pose=loc.truth_pose.GetOutputPort("pose"),
        )
        if loc.gnss is not None:
            ports["gnss"] = loc.gnss.GetOutputPort("fix")
    ports.update(
        ego_actuator=world.ego.forces.GetOutputPort("actuator"),
        controller_status=controller.GetOutputPort("status"),
        controller_command=controller.GetOutputPort("command"),
        observable=oracle.GetOutputPort("observable"),
        gaps=monitor.GetOutputPort("gaps"),
    )
    if w.infrastructure is not None:
        ports["v2i_stats"] = w.infrastructure.v2i.GetOutputPort("stats")
    if w.occlusion is not None:
        ports["visible_length"] = w.occlusion.GetOutputPort("visible_length")
        ports["occlusion_silent"] = w.occlusion.GetOutputPort("silent_sensors")
    for v in world.agents:
        ports[f"{v.name}_state"] = world.plant.get_state_output_port(v.instance)
    ports.update(w.faults.logged)
    return ports


def _export_ports(builder, world: World, w: _Wiring, controller, monitor) -> None:
    """Named exports, for users wiring this diagram into something bigger."""
    builder.ExportOutput(w.localization.truth_state, "ego_state_truth")
    builder.ExportOutput(w.localization.ego_state, "ego_state")
    builder.ExportOutput(w.obstacles, "obstacles")
    for lidar, scan in zip(w.lidars, w.scans):
        builder.ExportOutput(scan, f"{lidar.get_name()}_scan")
    builder.ExportOutput(controller.GetOutputPort("command"), "ego_command")
    builder.ExportOutput(controller.GetOutputPort("status"), "controller_status")
    builder.ExportOutput(monitor.GetOutputPort("contact"), "contact")
    builder.ExportOutput(world.scene_graph.get_query_output_port(), "query")


def _bag_sources(builder, s: Scenario, w: _Wiring, controller) -> BagSources:
    """What a bag records: every sensor in the diagram, ground truth, the EKF, the obstacle
    channels (onboard perception's, or the oracle's; the V2I link's) and the controller."""
    loc = w.localization.localization
    src = BagSources(
        w.localization.truth_state,
        controller.GetOutputPort("status"),
        s.controller.rate_hz,
        lidars=[lidar_source(lidar) for lidar in w.lidars],
        approaches=list(s.occlusion_approaches),
        obstacle_channels={"/perception/obstacles": w.channels.get("onboard", w.obstacles)},
    )
    if loc is not None:
        src.imu, src.imu_config, src.ekf, src.prior_map = loc.imu, s.ego.imu, loc.ekf, loc.prior_map
        src.gnss, src.gnss_rate_hz = loc.gnss, s.gnss.rate_hz
    if "v2i" in w.channels:
        src.obstacle_channels["/v2i/tracks"] = w.channels["v2i"]
    if w.infrastructure is not None and w.infrastructure.pole_camera is not None:
        src.cameras.append(pole_camera_source(w.infrastructure.pole_camera, s.infrastructure_camera))
    if w.onboard is not None and w.onboard.stereo is not None:
        name = s.ego.stereo.name
        src.cameras += stereo_sources(
            builder.GetSubsystemByName(f"{name}_left"), builder.GetSubsystemByName(f"{name}_right"), s.ego.stereo
        )
    return src


def _add_meshcat(builder, world: World, s: Scenario, policy: Policy, meshcat, w: _Wiring, controller):
    ports = VisualizedPorts(
        controller.GetOutputPort("status"),
        w.localization.ego_state,
        w.obstacles,
        w.occlusion.GetOutputPort("visible_length") if w.occlusion is not None else None,
        tuple((cfg, scan, lidar.spec.rotation_rate_hz) for cfg, lidar, scan in zip(s.ego.lidars, w.lidars, w.scans)),
        w.onboard.stereo_points if w.onboard is not None else None,
    )
    return add_meshcat(
        builder,
        world,
        meshcat,
        s.visualization,
        ports,
        s.controller.horizon_s,
        s.occlusion_approaches,
        s.infrastructure_camera,
        show_camera_frustum=policy.connected,
        stereo=s.ego.stereo,
        faults=s.faults,
    )


def _static_footprints(world: World, oracle: OraclePerception) -> list:
    plant = world.plant
    plant_context = plant.CreateDefaultContext()
    out = []
    for tgt in oracle.targets:
        if tgt.static:
            X_WB = plant.EvalBodyPoseInWorld(plant_context, plant.get_body(BodyIndex(tgt.body_index)))
            c = X_WB @ np.array([*tgt.footprint_center_B, 0.0])
            R = X_WB.rotation().matrix()
            out.append((tgt.name, (float(c[0]), float(c[1])), math.atan2(R[1, 0], R[0, 0]), tgt.half_extents))
    return out
