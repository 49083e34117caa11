"""PathDriver and CollisionMonitor through their ports."""

import math

import numpy as np
import pytest

from lbdrake.builder import build
from lbdrake.control.path import Path
from lbdrake.scenario import Scenario
from lbdrake.vehicle.path_driver import PathDriver, PathDriverConfig


def test_path_driver_holds_speed_and_steers_onto_its_path():
    d = PathDriver(Path([[0, 0], [0, -10]]), PathDriverConfig(speed_mps=3.0), 0.3, 4.0, name="rc")
    ctx = d.CreateDefaultContext()
    d.get_input_port().FixValue(ctx, [0.0, 0.0, -math.pi / 2, 0.0, -3.0, 0.0])
    d.ExecuteForcedEvents(ctx)
    accel, steer = d.get_output_port().Eval(ctx)
    assert accel == pytest.approx(0.0) and steer == pytest.approx(0.0, abs=1e-9)
    d.get_input_port().FixValue(ctx, [0.2, 0.0, -math.pi / 2, 0.0, -2.0, 0.0])   # slow, off to +x
    d.ExecuteForcedEvents(ctx)
    accel, steer = d.get_output_port().Eval(ctx)
    assert accel > 0
    assert steer < 0     # heading -y, the path lies to its right (-x): steer right


def _monitor_at(ego_xy, rc_xy):
    built = build(Scenario())
    ctx = built.diagram.CreateDefaultContext()
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.ego.joint.set_pose(pc, list(ego_xy), 0.0)
    built.ego.joint.set_translational_velocity(pc, [1.2, 0.0])
    built.agents[0].joint.set_pose(pc, list(rc_xy), -math.pi / 2)
    built.agents[0].joint.set_translational_velocity(pc, [0.0, -3.0])
    mctx = built.monitor.GetMyContextFromRoot(ctx)
    return built, built.monitor.GetOutputPort("contact").Eval(mctx), built.monitor.GetOutputPort("gaps").Eval(mctx)


def test_monitor_reports_gap_and_contact_with_relative_speed():
    built, contact, gaps = _monitor_at((0.0, 0.0), (1.75, 2.0))
    rc = built.monitor.other_names.index("rc_car")
    assert contact[0] == 0.0
    # Rover front face at y in [-0.225, 0.225], x = 0.3; RC car corner at (1.65, 1.775).
    assert gaps[rc] == pytest.approx(math.hypot(1.65 - 0.3, 1.775 - 0.225), abs=1e-3)
    wall = built.monitor.other_names.index("inside_corner_wall_along_rover_road")
    assert gaps[wall] == pytest.approx(0.75 - 0.225, abs=1e-6)
    built, contact, _ = _monitor_at((1.5, 0.0), (1.75, 0.3))
    assert contact[0] == 1.0 and built.monitor.other_names[int(contact[1])] == "rc_car"
    assert contact[2] == pytest.approx(math.hypot(1.2, 3.0), rel=1e-6)
