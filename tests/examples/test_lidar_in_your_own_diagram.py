"""The examples/ script: lbdrake's lidar in a Drake diagram with no lbdrake scenario at all."""

import importlib.util

import numpy as np
import pytest

from conftest import REPO


def _example():
    spec = importlib.util.spec_from_file_location("lidar_example", REPO / "examples" / "lidar_in_your_own_diagram.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_example_lidar_measures_the_wall_ahead_and_every_downward_beam_returns():
    ex = _example()
    result = ex.main()
    # Noise off: a near-horizontal beam straight ahead meets the east wall's inner face at
    # x = ROOM_X / 2, i.e. ROOM_X / 2 - the carrier's x from the sensor (float32 ray casting).
    assert result["measured_ahead_m"] == pytest.approx(ex.ROOM_X / 2 - ex.CARRIER_AT[0], abs=1e-3)
    assert result["rings"] == 16


def test_example_lidar_downward_beams_all_return_in_a_closed_room():
    ex = _example()
    diagram, plant, carrier, lidar = ex.build_room_with_lidar()
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant.SetFreeBodyPose(
        plant.GetMyMutableContextFromRoot(ctx), carrier, RigidTransform([*ex.CARRIER_AT, ex.LIDAR_HEIGHT - 0.3])
    )
    sim.AdvanceTo(1.05 / lidar.spec.rotation_rate_hz)
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    columns = lidar.spec.columns
    elevations = np.sort(np.asarray(lidar.spec.elevations_deg))
    downward = int(np.sum(elevations < 0))  # VLP-16: -15..-1 deg, 8 beams
    # Every beam pointing down meets the floor or a wall within range (4-7 m), strongly enough to
    # return for sure: exactly one point per downward beam per column; the carrier never
    # appears (its own box is left out of the lidar's scene).
    assert np.count_nonzero(scan.ring < downward) == downward * columns
    assert len(scan) <= len(elevations) * columns
    assert np.all(np.linalg.norm(scan.xyz, axis=1) > 0.3)
