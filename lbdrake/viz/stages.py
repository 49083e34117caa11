"""Build stage: Meshcat. The scene (SceneGraph illustration geometry), paths, conflict zones and
the pole camera's frustum, the controller's view, perceived obstacles and the point clouds, all
recorded into the replay."""

from __future__ import annotations

import dataclasses as dc

from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role

from lbdrake.viz.meshcat_scene import (
    ControllerVisualizer,
    FaultVisualizer,
    LidarCloudRecorder,
    PerceptionVisualizer,
    draw_junction,
    draw_static_scene,
)


@dc.dataclass(frozen=True)
class VisualizedPorts:
    """What the Meshcat stage shows, from the earlier stages."""

    status: object  # the controller's ControllerStatus port
    ego_state: object
    obstacles: object
    visible_length: object | None = None
    lidar_scans: tuple = ()  # (lidar config, scan port, rotation rate Hz) per simulated lidar
    stereo_points: object | None = None


def add_meshcat(
    builder,
    world,
    meshcat,
    config,
    ports: VisualizedPorts,
    horizon_s: float,
    approaches=(),
    camera=None,
    show_camera_frustum: bool = False,
    stereo=None,
    faults=(),
) -> MeshcatVisualizer:
    """``config`` is the VisualizationConfig; ``approaches`` the hidden approaches (conflict zones;
    with their phantoms under caution); ``camera`` the pole camera's config, its frustum drawn
    when it is in use; ``stereo`` the rover's StereoCameraConfig; ``faults`` the fault timeline
    (a marker per fault while it lasts)."""
    period = 1.0 / config.publish_rate_hz
    params = MeshcatVisualizerParams(publish_period=period, role=Role.kIllustration, prefix="scene")
    visualizer = MeshcatVisualizer.AddToBuilder(builder, world.scene_graph, meshcat, params)
    draw_static_scene(meshcat, world.vehicles, config.show_paths, camera.position)
    draw_junction(meshcat, approaches, camera if show_camera_frustum else None)
    cv = builder.AddSystem(
        ControllerVisualizer(
            meshcat, period, horizon_s, approaches=approaches if ports.visible_length is not None else ()
        )
    )
    builder.Connect(ports.status, cv.GetInputPort("status"))
    builder.Connect(ports.ego_state, cv.GetInputPort("ego_state"))
    builder.Connect(ports.obstacles, cv.GetInputPort("obstacles"))
    if ports.visible_length is not None:
        builder.Connect(ports.visible_length, cv.GetInputPort("visible_length"))
    if faults:
        fv = builder.AddSystem(
            FaultVisualizer(meshcat, period, faults, camera.position if show_camera_frustum else None)
        )
        builder.Connect(ports.ego_state, fv.GetInputPort("ego_state"))
    if config.show_perceived:
        pv = builder.AddSystem(PerceptionVisualizer(meshcat, period))
        builder.Connect(ports.obstacles, pv.get_input_port())
    if config.show_lidar:
        for lidar_cfg, scan, rate_hz in ports.lidar_scans:
            rec = builder.AddSystem(
                LidarCloudRecorder(
                    meshcat,
                    lidar_cfg.name,
                    1.0 / rate_hz,
                    every=config.lidar_replay_every,
                    colour_by=lidar_cfg.colour_by,
                )
            )
            builder.Connect(scan, rec.get_input_port())
    if config.show_stereo and ports.stereo_points is not None:
        rec = builder.AddSystem(
            LidarCloudRecorder(
                meshcat,
                stereo.name,
                1.0 / stereo.rate_hz,
                every=config.lidar_replay_every,
                colour_by="intensity",
                point_size=0.03,
            )
        )
        builder.Connect(ports.stereo_points, rec.get_input_port())
    return visualizer
