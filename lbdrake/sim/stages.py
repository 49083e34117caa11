"""Build stage: monitors and loggers. The collision monitor (SceneGraph proximity: contact and gap
to everything), the detection recorder (first report of each agent per perception channel) and
the vector logs the outcome metrics are computed from."""

from __future__ import annotations

import math

from pydrake.systems.primitives import VectorLogSink

from lbdrake.geometry.bodies import body_label, collision_ids, static_bodies_with_geometry
from lbdrake.sim.collision_monitor import CollisionMonitor
from lbdrake.sim.detection_recorder import DetectionRecorder


def add_collision_monitor(builder, world) -> CollisionMonitor:
    """Contact and gaps between the rover and every agent, then every static body."""
    plant = world.plant
    others = [(v.name, collision_ids(plant, v.body), int(v.body.index()), True) for v in world.agents]
    others += [
        (body_label(plant, b, world.world_instance), plant.GetCollisionGeometriesForBody(b), None, False)
        for b in static_bodies_with_geometry(plant)
    ]
    monitor = builder.AddSystem(
        CollisionMonitor(collision_ids(plant, world.ego.body), int(world.ego.body.index()), others)
    )
    builder.Connect(world.scene_graph.get_query_output_port(), monitor.GetInputPort("query"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(), monitor.GetInputPort("body_spatial_velocities"))
    return monitor


def add_detection_recorder(builder, world, channels: dict, rate_hz: float) -> DetectionRecorder:
    """When each channel (``{name: ObstacleList port}``) first reported each agent."""
    agents = [(int(v.body.index()), math.hypot(v.half_length, v.half_width)) for v in world.agents]
    recorder = builder.AddSystem(
        DetectionRecorder(list(channels), agents, int(world.ego.body.index()), rate_hz=rate_hz)
    )
    builder.Connect(world.plant.get_body_poses_output_port(), recorder.GetInputPort("body_poses"))
    for channel, port in channels.items():
        builder.Connect(port, recorder.GetInputPort(f"obstacles_{channel}"))
    return recorder


def add_loggers(builder, ports: dict, log_rate_hz: float) -> dict:
    """A VectorLogSink per ``{name: port}`` at the log rate; returns ``{name: sink}``."""
    loggers = {}
    for name, port in ports.items():
        sink = builder.AddSystem(VectorLogSink(port.size(), 1.0 / log_rate_hz))
        sink.set_name(f"log_{name}")
        builder.Connect(port, sink.get_input_port())
        loggers[name] = sink
    return loggers
