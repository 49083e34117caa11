"""Build stage: the rover's collision-aware controller, its parameters derived from the rover's
dynamics (mu-limited deceleration, response time) and its policy, wired to whatever the earlier
stages provide (state estimate, obstacles, visible lengths, V2I stats)."""

from __future__ import annotations

import dataclasses as dc

from lbdrake.control.collision_aware_controller import CollisionAwareController, ControllerConfig, EgoGeometry
from lbdrake.control.policy import Caution, Policy
from lbdrake.vehicle.stages import Vehicle
from lbdrake.vehicle.vehicle_forces import VehicleDynamicsConfig, braking_decel, stopping_distance


@dc.dataclass(frozen=True)
class ControllerInputs:
    """The ports the controller reads; None where the diagram has no such source."""

    ego_state: object
    obstacles: object
    visible_length: object | None = None
    v2i_stats: object | None = None
    channel_visible_length: object | None = None


def response_time_s(dynamics: VehicleDynamicsConfig, config: ControllerConfig) -> float:
    """From a decision to the brakes acting: the brake dead time and lag, and one control period."""
    return dynamics.dead_time_s + dynamics.lag_time_constant_s + 1.0 / config.rate_hz


def make_controller(
    config: ControllerConfig,
    ego: Vehicle,
    cruise_speed_mps: float,
    dynamics: VehicleDynamicsConfig,
    friction_mu: float,
    policy: Policy,
    approaches=(),
    camera_position=None,
    v2i_coverage_m=(),
    sensor_positions_B=None,
    camera_point_height_frac: float = 0.5,
    detection_latency_s: float = 0.0,
    camera_confirmation_s: float = 0.0,
    channel_detection_s=(),
) -> CollisionAwareController:
    """The controller block for the rover (no wiring): usable on its own in unit tests.
    ``sensor_positions_B``: per obstacle source, its sensor's position on the rover (body frame,
    e.g. ``{"lidar": lidar.mount.xyz}``): remembered obstacles that sensor sees through are
    forgotten (none given: only the memory's time and static-evidence rules apply).
    ``detection_latency_s``, ``camera_confirmation_s``, ``channel_detection_s`` (per occlusion
    monitor channel): the perception pipeline's latencies the caution counts
    (perception/pipeline_latency.py; 0 or empty: none)."""
    return CollisionAwareController(
        config,
        ego.path,
        cruise_speed_mps,
        EgoGeometry(ego.half_length, ego.half_width, dynamics.wheelbase_m, ego.height),
        max_decel_mps2=braking_decel(dynamics, friction_mu),
        max_accel_mps2=dynamics.max_accel_mps2,
        stopping_distance=lambda v: stopping_distance(v, dynamics, friction_mu),
        caution=policy.caution.value,
        # Caution watches the hidden approaches' conflict points; without caution there are none.
        conflict_points=[a.lane[0] for a in approaches] if policy.caution is not Caution.OFF else (),
        response_time_s=response_time_s(dynamics, config),
        detection_latency_s=detection_latency_s,
        camera_confirmation_s=camera_confirmation_s,
        channel_detection_s=channel_detection_s if policy.caution is not Caution.OFF else (),
        camera_position=camera_position if policy.connected else None,
        v2i_coverage_m=v2i_coverage_m if policy.caution.uses_v2i else (),
        sensor_positions_B=sensor_positions_B,
        camera_point_height_frac=camera_point_height_frac,
    )


def add_controller(
    builder, controller: CollisionAwareController, inputs: ControllerInputs, ego: Vehicle
) -> CollisionAwareController:
    builder.AddSystem(controller)
    builder.Connect(inputs.ego_state, controller.GetInputPort("ego_state"))
    if inputs.visible_length is not None:
        builder.Connect(inputs.visible_length, controller.GetInputPort("visible_length"))
    if inputs.channel_visible_length is not None and controller.channel_detection_s:
        builder.Connect(inputs.channel_visible_length, controller.GetInputPort("channel_visible_length"))
    if inputs.v2i_stats is not None:
        builder.Connect(inputs.v2i_stats, controller.GetInputPort("v2i_stats"))
    builder.Connect(inputs.obstacles, controller.GetInputPort("obstacles"))
    builder.Connect(controller.GetOutputPort("command"), ego.forces.GetInputPort("command"))
    return controller
