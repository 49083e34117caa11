"""PathDriver through its ports."""

import math

import pytest

from lbdrake.control.path import Path
from lbdrake.vehicle.path_driver import PathDriver, PathDriverConfig


def test_path_driver_holds_speed_and_steers_onto_its_path():
    d = PathDriver(Path([[0, 0], [0, -10]]), PathDriverConfig(speed_mps=3.0), 0.3, 4.0, name="rc")
    ctx = d.CreateDefaultContext()
    d.get_input_port().FixValue(ctx, [0.0, 0.0, -math.pi / 2, 0.0, -3.0, 0.0])
    d.ExecuteForcedEvents(ctx)
    accel, steer = d.get_output_port().Eval(ctx)
    assert accel == pytest.approx(0.0) and steer == pytest.approx(0.0, abs=1e-9)
    d.get_input_port().FixValue(ctx, [0.2, 0.0, -math.pi / 2, 0.0, -2.0, 0.0])  # slow, off to +x
    d.ExecuteForcedEvents(ctx)
    accel, steer = d.get_output_port().Eval(ctx)
    assert accel > 0
    assert accel == pytest.approx(PathDriverConfig().speed_gain_per_s * (3.0 - 2.0))  # P control on speed
    assert steer < 0  # heading -y, the path lies to its right (-x): steer right
    d.get_input_port().FixValue(ctx, [0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0])  # at rest: 3 x 3 > 4
    d.ExecuteForcedEvents(ctx)
    accel, _ = d.get_output_port().Eval(ctx)
    assert accel == pytest.approx(4.0)  # the max_accel limit


def _stop_and_go_driver(stop_at=5.0, duration=1.5, a_max=2.0):
    from lbdrake.vehicle.path_driver import SpeedProfile

    cfg = PathDriverConfig(
        speed_mps=2.0, profile=SpeedProfile("stop_and_go", stop_at_s_m=stop_at, stop_duration_s=duration)
    )
    return PathDriver(Path([[0, 0], [20, 0]]), cfg, 0.3, a_max, name="walker")


def test_stop_and_go_brakes_to_rest_at_its_stop_point_waits_and_goes_on():
    d = _stop_and_go_driver()
    # Far from the stop: cruise. Within v^2 / 2a of it: the speed allowed is sqrt(2 a d).
    assert d.target_speed(0.0, 0.0, 2.0, -math.inf) == (2.0, -math.inf)
    v, _ = d.target_speed(0.0, 5.0 - 0.25, 2.0, -math.inf)
    assert v == pytest.approx(math.sqrt(2 * 2.0 * 0.25))
    # At the stop point and at rest: the stop begins; it lasts stop_duration_s, then cruise for good.
    assert d.target_speed(3.0, 5.0, 0.01, -math.inf) == (0.0, 3.0)
    assert d.target_speed(4.4, 5.0, 0.0, 3.0) == (0.0, 3.0)
    assert d.target_speed(4.5, 5.0, 0.0, 3.0) == (2.0, math.inf)
    assert d.target_speed(9.0, 12.0, 2.0, math.inf) == (2.0, math.inf)


def test_stop_and_go_in_a_diagram_waits_the_stop_duration():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    d = _stop_and_go_driver(stop_at=0.0, duration=0.5)
    builder = DiagramBuilder()
    builder.AddSystem(d)
    at_rest = builder.AddSystem(ConstantVectorSource([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))  # at the stop point
    builder.Connect(at_rest.get_output_port(), d.get_input_port())
    sim = Simulator(builder.Build())
    ctx = d.GetMyContextFromRoot(sim.get_context())
    sim.AdvanceTo(0.4)
    assert d.get_output_port().Eval(ctx)[0] == pytest.approx(0.0)  # waiting: hold at 0 m/s
    sim.AdvanceTo(0.6)
    assert d.get_output_port().Eval(ctx)[0] == pytest.approx(2.0)  # gone on: a_max towards 2 m/s


def test_from_rest_agents_start_standing_and_constant_ones_at_speed():
    from conftest import SCENARIOS
    from lbdrake.builder import build
    from lbdrake.scenario import load_scenario

    base = ["perception_source: oracle", "localization: ground_truth", "policy: onboard"]
    built = build(
        load_scenario(SCENARIOS / "blind_corner.yaml", "condition_1", base + ["agents[0].profile: {kind: from_rest}"])
    )
    assert built.agents[0].start_speed == 0.0
    built = build(load_scenario(SCENARIOS / "blind_corner.yaml", "condition_1", base))
    assert built.agents[0].start_speed == pytest.approx(2.975)
