"""Build stage: the infrastructure side of the connected policies. The pole camera's images go to
its own detector (OpenCV detection, homography, MLR, tracking) and its tracks over the V2I link
to the rover; on the oracle reference, the oracle's camera channel travels over the same link."""

from __future__ import annotations

import dataclasses as dc

from lbdrake.comms.v2i_link import V2iConfig, V2iLink
from lbdrake.faults.injection import FaultInjector
from lbdrake.faults.timeline import windows
from lbdrake.geometry.bodies import body_samples, footprint
from lbdrake.messages import ObstacleList
from lbdrake.perception.camera_calibration import calibrate, calibration_placements
from lbdrake.perception.camera_detector import CameraDetector
from lbdrake.sensors.infrastructure_camera import add_infrastructure_camera, check_sees_junction, mover_boxes
from lbdrake.vehicle.stages import World


@dc.dataclass
class Infrastructure:
    received: object  # the rover's side of the link: ObstacleList port
    v2i: V2iLink
    camera_detector: CameraDetector | None = None  # None on the oracle reference
    pole_camera: object | None = None
    tracks: object | None = None  # the camera side's tracks as they leave for the link (after its faults)


def _link(builder, v2i_cfg: V2iConfig, seed: int, faults: FaultInjector, tracks) -> V2iLink:
    """The link, sending the camera side's ``tracks`` through the pole camera's faults, with its own."""
    faults.report("v2i")
    v2i = builder.AddSystem(
        V2iLink(
            v2i_cfg,
            seed,
            outages=windows(faults.faults, "v2i", "outage"),
            freezes=windows(faults.faults, "v2i", "freeze"),
        )
    )
    builder.Connect(tracks, v2i.GetInputPort("tracks"))
    return v2i


def add_infrastructure(
    builder,
    world: World,
    camera_cfg,
    v2i_cfg: V2iConfig,
    seed: int,
    oracle_camera_obstacles=None,
    faults: FaultInjector | None = None,
) -> Infrastructure:
    """The rendered pole camera and its detector, or (``oracle_camera_obstacles`` given) the
    oracle's camera channel, sent over the V2I link (latency, loss, staleness, the scenario's
    pole-camera and link faults)."""
    faults = faults or FaultInjector()
    if oracle_camera_obstacles is not None:
        tracks = faults.pole_camera_tracks(builder, oracle_camera_obstacles, ObstacleList())
        v2i = _link(builder, v2i_cfg, seed, faults, tracks)
        return Infrastructure(v2i.GetOutputPort("received"), v2i, tracks=tracks)
    check_sees_junction(camera_cfg)
    cameras = world.camera_scene(builder)
    movers = [(cameras.frame_id(fid), corners) for fid, corners in mover_boxes(world.plant, world.scene_graph)]
    pole_camera = add_infrastructure_camera(builder, cameras.scene_graph, camera_cfg, movers)
    detector = builder.AddSystem(
        CameraDetector(camera_cfg.detector, camera_cfg.rate_hz, camera_cfg.brightness, camera_cfg.noise_sigma, seed)
    )
    builder.Connect(pole_camera.color_image_output_port(), detector.GetInputPort("image"))
    tracks = faults.pole_camera_tracks(builder, detector.GetOutputPort("tracks"), ObstacleList())
    v2i = _link(builder, v2i_cfg, seed, faults, tracks)
    return Infrastructure(v2i.GetOutputPort("received"), v2i, detector, pole_camera, tracks)


def calibrate_pole_camera(
    diagram, world: World, infrastructure: Infrastructure, camera_cfg, agent_start_s_m: list[float], seed: int
) -> None:
    """Seed 003's set-up before the trials, once the diagram is built: background, grid
    homography, and the MLR fitted on every agent placed along its own path (from before its
    start, ``agent_start_s_m``) where the camera sees it."""
    if infrastructure.camera_detector is None:
        return
    samples = []
    for agent, start_s in zip(world.agents, agent_start_s_m):
        centre_B, _ = footprint(body_samples(world.plant, world.scene_graph, agent.body, 0.05))
        placements = calibration_placements(agent.path, camera_cfg, s_from=min(0.0, start_s - 1.0))
        samples.append((agent.joint, (float(centre_B[0]), float(centre_B[1])), placements))
    infrastructure.camera_detector.set_calibration(
        calibrate(
            diagram,
            infrastructure.pole_camera,
            world.plant,
            camera_cfg,
            camera_cfg.detector,
            [v.joint for v in world.vehicles],
            samples,
            seed,
        )
    )
