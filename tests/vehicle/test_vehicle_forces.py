"""VehicleForces through its ports, and braking physics in a Drake plant."""

import math

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import PlanarJoint
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from lbdrake.paths import add_lbdrake_package
from lbdrake.vehicle.vehicle_forces import GRAVITY, VehicleDynamicsConfig, VehicleForces, stopping_distance

MASS = 20.0


def _forces(config=None, mu=0.85):
    sys = VehicleForces(config or VehicleDynamicsConfig(), MASS, mu, name="test")
    ctx = sys.CreateDefaultContext()
    return sys, ctx


def _step(sys, ctx, n=1):
    for _ in range(n):
        state = ctx.get_discrete_state().Clone()
        sys.CalcForcedDiscreteVariableUpdate(ctx, state)
        ctx.SetDiscreteState(state)


def test_straight_driving_has_no_lateral_force_and_drive_force_is_m_a():
    sys, ctx = _forces()
    sys.set_initial_actuator(ctx, accel_mps2=1.0)
    sys.GetInputPort("command").FixValue(ctx, [1.0, 0.0])
    yaw = 0.7
    sys.GetInputPort("state").FixValue(ctx, [0, 0, yaw, math.cos(yaw), math.sin(yaw), 0])
    f = sys.GetOutputPort("generalized_force").Eval(ctx)
    np.testing.assert_allclose(f[:2], MASS * 1.0 * np.array([math.cos(yaw), math.sin(yaw)]), atol=1e-9)
    assert f[2] == pytest.approx(0.0, abs=1e-9)


def test_dead_time_then_first_order_lag():
    cfg = VehicleDynamicsConfig(dead_time_s=0.05, lag_time_constant_s=0.04, max_decel_mps2=3.0)
    sys, ctx = _forces(cfg)
    sys.GetInputPort("command").FixValue(ctx, [-10.0, 0.0])  # clipped to -3
    sys.GetInputPort("state").FixValue(ctx, [0, 0, 0, 1.0, 0, 0])
    n_dead = round(cfg.dead_time_s / sys.period_s)
    _step(sys, ctx, n_dead)
    assert sys.GetOutputPort("actuator").Eval(ctx)[0] == 0.0  # nothing during dead time
    n_tau = round(cfg.lag_time_constant_s / sys.period_s)
    _step(sys, ctx, n_tau)
    a = sys.GetOutputPort("actuator").Eval(ctx)[0]
    assert a == pytest.approx(-3.0 * (1 - math.exp(-1)), rel=1e-6)  # 63 % after one tau
    f = sys.GetOutputPort("generalized_force").Eval(ctx)
    assert f[0] == pytest.approx(MASS * a)


def test_friction_caps_traction_and_braking():
    cfg = VehicleDynamicsConfig(max_accel_mps2=20.0, max_decel_mps2=20.0, dead_time_s=0.0)
    sys, ctx = _forces(cfg, mu=0.5)
    sys.GetInputPort("command").FixValue(ctx, [15.0, 0.0])
    sys.GetInputPort("state").FixValue(ctx, [0, 0, 0, 1.0, 0, 0])
    _step(sys, ctx, 1000)  # 20 lag time constants
    assert sys.GetOutputPort("actuator").Eval(ctx)[0] == pytest.approx(0.5 * GRAVITY, rel=1e-6)


def test_lateral_slip_is_opposed_and_saturates():
    sys, ctx = _forces(mu=0.85)
    sys.GetInputPort("command").FixValue(ctx, [0.0, 0.0])
    sys.GetInputPort("state").FixValue(ctx, [0, 0, 0, 0.0, 0.01, 0])  # slow sideways slip
    f = sys.GetOutputPort("generalized_force").Eval(ctx)
    assert f[1] < 0 and f[0] == pytest.approx(0.0, abs=1e-9)
    sys.GetInputPort("state").FixValue(ctx, [0, 0, 0, 0.0, 5.0, 0])  # a skid
    f = sys.GetOutputPort("generalized_force").Eval(ctx)
    assert f[1] == pytest.approx(-0.85 * MASS * GRAVITY, rel=1e-6)  # both axles at mu*N


def _braking_run(v0, mu, cfg, time_step=1e-3):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=time_step)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    (rover,) = parser.AddModels(url="package://lbdrake/rover.sdf")
    body = plant.GetBodyByName("body", rover)
    joint = plant.AddJoint(PlanarJoint("planar", plant.world_frame(), body.body_frame()))
    plant.Finalize()
    forces = builder.AddSystem(VehicleForces(cfg, body.default_mass(), mu, name="rover", plant_time_step_s=time_step))
    brake = builder.AddSystem(ConstantVectorSource([-100.0, 0.0]))  # full brake from t = 0
    builder.Connect(brake.get_output_port(), forces.GetInputPort("command"))
    builder.Connect(plant.get_state_output_port(rover), forces.GetInputPort("state"))
    builder.Connect(forces.GetOutputPort("generalized_force"), plant.get_applied_generalized_force_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    joint.set_translational_velocity(pc, [v0, 0.0])
    sim.AdvanceTo(v0 / min(mu * GRAVITY, cfg.max_decel_mps2) + cfg.dead_time_s + 1.0)
    x = plant.GetPositions(pc)
    return x[joint.position_start()], plant.GetVelocities(pc)


@pytest.mark.parametrize("mu", [0.85, 0.5])
@pytest.mark.parametrize("v0", [1.2, 2.5])
# 1 ms: the default; 4 ms: the sweeps' fast dynamics (the actuator follows the plant's step).
@pytest.mark.parametrize("time_step", [1e-3, 4e-3])
def test_stopping_distance_matches_formula(mu, v0, time_step):
    # a_max = 6 m/s^2: the brake limits on dry floor (mu g = 8.3), friction limits on wet (4.9).
    cfg = VehicleDynamicsConfig(max_decel_mps2=6.0, dead_time_s=0.1, lag_time_constant_s=0.05)
    distance, v_end = _braking_run(v0, mu, cfg, time_step)
    a = min(mu * GRAVITY, cfg.max_decel_mps2)
    tau, td = cfg.lag_time_constant_s, cfg.dead_time_s
    expected = v0 * td + v0 * tau - a * tau**2 / 2 + v0**2 / (2 * a)
    assert expected == pytest.approx(stopping_distance(v0, cfg, mu))
    assert distance == pytest.approx(expected, rel=0.02)
    assert np.linalg.norm(v_end) < 1e-3  # held at rest, not reversed
