"""Build stages of perception: the oracle reference (always there: it tells the metrics what the
sensors could have seen), the rover's own perception (deskew, lidar + stereo fusion, obstacle
detector), merging of the obstacle channels, and the occlusion monitor for caution."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform

from lbdrake.errors import ScenarioError
from lbdrake.faults.injection import FaultInjector
from lbdrake.geometry.bodies import body_label, body_samples, footprint, static_bodies_with_geometry
from lbdrake.messages import LidarScan
from lbdrake.perception.deskew import Deskew
from lbdrake.perception.lidar_stereo_fusion import FusionConfig, LidarStereoFusion
from lbdrake.perception.obstacle_detector import ObstacleDetector, ObstacleDetectorConfig
from lbdrake.perception.obstacle_merger import ObstacleMerger
from lbdrake.perception.occlusion_monitor import CameraCoverage, LidarCoverage, OcclusionMonitor, SensorHeartbeat
from lbdrake.perception.oracle import OracleConfig, OraclePerception, OracleTarget
from lbdrake.sensors.lidar import LidarConfig
from lbdrake.sensors.stereo_camera import StereoCameraConfig, add_stereo_camera
from lbdrake.vehicle.stages import World

# oracle: ground truth filtered by visibility (a labelled reference, the upper bound of
# perception), its camera channel sent over the V2I link; sensors: every obstacle from a
# simulated sensor: the rover's lidar (+ stereo) through the obstacle detector, and the pole
# camera's images through its own detector (perception/camera_detector.py) over the V2I link.
PERCEPTION_SOURCES = ("oracle", "sensors")
# Agents are small: sampled finely enough to resolve the lidar's rings on them.
AGENT_SAMPLE_SPACING_M = 0.03


def oracle_targets(world: World, spacing_m: float) -> list[OracleTarget]:
    """Every static body with geometry, then every agent, as the oracle's targets."""
    plant, targets = world.plant, []
    for b in static_bodies_with_geometry(plant):
        targets.append(
            _target(
                world, b, len(targets), static=True, spacing=spacing_m, name=body_label(plant, b, world.world_instance)
            )
        )
    for v in world.agents:
        targets.append(
            _target(
                world, v.body, len(targets), static=False, spacing=min(spacing_m, AGENT_SAMPLE_SPACING_M), name=v.name
            )
        )
    return targets


def _target(world: World, body, idx, static, spacing, name) -> OracleTarget:
    plant = world.plant
    p = body_samples(plant, world.scene_graph, body, spacing)
    centre, half = footprint(p)
    bodies = [body] if static else [b for b in plant.GetBodiesWeldedTo(body) if b.index() != plant.world_body().index()]
    X_WB = plant.EvalBodyPoseInWorld(plant.CreateDefaultContext(), body) if static else RigidTransform()
    z = (X_WB @ p.T).T[:, 2] if static else p[:, 2]
    return OracleTarget(
        id=idx,
        name=name,
        z_range=(float(z.min()), float(z.max())),
        frame_id=plant.GetBodyFrameIdOrThrow(body.index()),
        body_index=int(body.index()),
        samples_B=p,
        footprint_center_B=(float(centre[0]), float(centre[1])),
        half_extents=(float(half[0]), float(half[1])),
        static=static,
        frame_ids=frozenset(plant.GetBodyFrameIdOrThrow(b.index()) for b in bodies),
    )


def add_oracle(
    builder,
    world: World,
    config: OracleConfig,
    lidar: LidarConfig,
    camera,
    report_onboard: bool,
    camera_raycaster=None,
    stereo: StereoCameraConfig | None = None,
) -> OraclePerception:
    """The oracle reference. With sensor perception its channels only tell the metrics what the
    lidar (and the stereo camera) and the pole camera could have seen (first observable); they
    report nothing. ``camera`` (the pole camera's config) is None without a link; ``stereo`` the
    rover's stereo camera, modelled when it is enabled and ``config.model_stereo``."""
    spec = lidar.resolved()
    oracle = builder.AddSystem(
        OraclePerception(
            config,
            world.raycaster(onboard=True),
            oracle_targets(world, config.sample_spacing_m),
            world.ego_frame,
            lidar.mount.transform(),
            beam_elevations_deg=spec.elevations_deg,
            lidar_range_m=spec.max_range_m,
            lidar_min_range_m=spec.min_range_m,
            horizontal_fov_deg=spec.horizontal_fov_deg,
            fov_center_deg=lidar.fov_center_deg,
            camera=camera,
            raycaster_camera=camera_raycaster,
            # The camera channel's delay here is its processing only: the V2I link adds its own.
            camera_latency_s=0.0,
            report_onboard=report_onboard,
            stereo=stereo if stereo is not None and stereo.enabled and config.model_stereo else None,
        )
    )
    builder.Connect(world.scene_graph.get_query_output_port(), oracle.GetInputPort("query"))
    builder.Connect(
        world.plant.get_body_spatial_velocities_output_port(), oracle.GetInputPort("body_spatial_velocities")
    )
    return oracle


@dc.dataclass
class OnboardPerception:
    obstacles: object  # ObstacleList port of the rover's own sensors
    detector: ObstacleDetector
    stereo: object | None  # the StereoDepth block, when the rover has a stereo camera
    stereo_points: object | None  # its points as the fusion gets them (after the stereo faults)


def add_onboard_perception(
    builder,
    world: World,
    detector_cfg: ObstacleDetectorConfig,
    stereo_cfg: StereoCameraConfig,
    lidar,
    deskew: Deskew | None,
    ego_state,
    seed: int,
    prior_map=None,
    scan=None,
    faults: FaultInjector | None = None,
) -> OnboardPerception:
    """Deskew (unless localization already deskews) -> [lidar + stereo fusion] -> detector. The
    prior map's surfaces (``prior_map``) tell the detector which clusters are a wall seen at a
    grazing angle, not a moving object. ``scan``: the lidar's scan as it reaches its readers
    (default the lidar's own port); ``faults``: the stereo camera's, put where its points enter."""
    faults = faults or FaultInjector()
    if deskew is None:
        deskew = builder.AddSystem(Deskew(lidar.X_BS, name=f"{lidar.get_name()}_deskew"))
        builder.Connect(scan if scan is not None else lidar.GetOutputPort("scan"), deskew.GetInputPort("scan"))
        builder.Connect(ego_state, deskew.GetInputPort("ego_state"))
    detector = builder.AddSystem(
        ObstacleDetector(
            detector_cfg,
            lidar.X_BS,
            rate_hz=lidar.spec.rotation_rate_hz,
            prior_structure=prior_map.points if prior_map is not None else None,
        )
    )
    detector_input = deskew.GetOutputPort("scan")
    stereo = stereo_points = None
    if stereo_cfg.enabled:
        # Seed 000: lidar + binocular camera; stereo sees what falls under the lidar's beams.
        stereo = add_stereo_camera(
            builder,
            world.plant,
            world.scene_graph,
            stereo_cfg,
            world.ego.body,
            seed,
            camera_scene=world.camera_scene(builder),
        )
        fusion = builder.AddSystem(LidarStereoFusion(FusionConfig(), stereo_cfg, lidar.X_BS.inverse() @ stereo.X_BC))
        stereo_points = faults.stereo_points(builder, stereo.GetOutputPort("points"), LidarScan.empty(stereo_cfg.name))
        builder.Connect(deskew.GetOutputPort("scan"), fusion.GetInputPort("lidar_scan"))
        builder.Connect(stereo_points, fusion.GetInputPort("stereo_points"))
        detector_input = fusion.GetOutputPort("points")
    builder.Connect(detector_input, detector.GetInputPort("scan"))
    builder.Connect(ego_state, detector.GetInputPort("ego_state"))
    return OnboardPerception(detector.GetOutputPort("obstacles"), detector, stereo, stereo_points)


def merge_obstacle_channels(builder, channels: dict):
    """One ObstacleList for the controller from every channel (``{name: port}``); a single
    channel passes through."""
    if len(channels) == 1:
        return next(iter(channels.values()))
    merger = builder.AddSystem(ObstacleMerger(list(channels)))
    for channel, port in channels.items():
        builder.Connect(port, merger.GetInputPort(f"obstacles_{channel}"))
    return merger.GetOutputPort("obstacles")


# The occlusion monitor's coverages (and its ``silent_sensors`` entries), in this order; the
# stereo camera's only where the rover has one.
COVERAGE_SENSORS = ("lidar", "stereo")


def add_occlusion_monitor(
    builder,
    world: World,
    approaches,
    lidar: LidarConfig,
    detector_cfg: ObstacleDetectorConfig,
    stereo,
    stereo_cfg: StereoCameraConfig,
    rate_hz: float,
    policy_name: str,
    scan=None,
    stereo_points=None,
) -> OcclusionMonitor:
    """How much of each hidden approach the rover's sensors can vouch for: the lidar where enough
    rings cross a phantom, the stereo camera inside its frustum -- each only while its data
    (``scan``, ``stereo_points``: as their readers get them, after any faults) keeps coming; a
    sensor not simulated (the oracle reference) is taken on trust."""
    if not approaches:
        raise ScenarioError(
            f"field 'occlusion_approaches': policy '{policy_name}' needs the hidden approaches of the map (none given)"
        )
    spec = lidar.resolved()
    heartbeats = [SensorHeartbeat("lidar", 1.0 / spec.rotation_rate_hz) if scan is not None else None]
    coverages = [
        LidarCoverage(
            lidar.mount.transform(),
            np.radians(np.asarray(spec.elevations_deg, float)),
            detector_cfg.ground_clearance_m,
            detector_cfg.min_rings,
            min(spec.max_range_m, detector_cfg.max_range_m),
            horizontal_fov_rad=math.radians(spec.horizontal_fov_deg),
            fov_center_rad=math.radians(lidar.fov_center_deg),
            min_range_m=spec.min_range_m,
        )
    ]
    if stereo is not None:
        coverages.append(
            CameraCoverage(
                stereo.X_BC,
                math.tan(math.radians(stereo_cfg.hfov_deg) / 2),
                math.tan(math.radians(stereo_cfg.vfov_deg) / 2),
                stereo_cfg.max_depth_m,
            )
        )
        heartbeats.append(SensorHeartbeat("stereo", 1.0 / stereo_cfg.rate_hz) if stereo_points is not None else None)
    occlusion = builder.AddSystem(
        OcclusionMonitor(
            approaches,
            world.raycaster(onboard=True),
            world.ego_frame,
            coverages,
            rate_hz=rate_hz,
            heartbeats=heartbeats,
        )
    )
    builder.Connect(world.scene_graph.get_query_output_port(), occlusion.GetInputPort("query"))
    for hb, port in zip(heartbeats, (scan, stereo_points)):
        if hb is not None:
            builder.Connect(port, occlusion.GetInputPort(f"data_{hb.name}"))
    return occlusion
