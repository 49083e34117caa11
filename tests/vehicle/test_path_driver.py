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
    d.get_input_port().FixValue(ctx, [0.2, 0.0, -math.pi / 2, 0.0, -2.0, 0.0])   # slow, off to +x
    d.ExecuteForcedEvents(ctx)
    accel, steer = d.get_output_port().Eval(ctx)
    assert accel > 0
    assert accel == pytest.approx(PathDriverConfig().speed_gain_per_s * (3.0 - 2.0))   # P control on speed
    assert steer < 0     # heading -y, the path lies to its right (-x): steer right
    d.get_input_port().FixValue(ctx, [0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0])    # at rest: 3 x 3 > 4
    d.ExecuteForcedEvents(ctx)
    accel, _ = d.get_output_port().Eval(ctx)
    assert accel == pytest.approx(4.0)                                            # the max_accel limit
