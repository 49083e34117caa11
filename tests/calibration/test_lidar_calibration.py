"""Lidar-to-lidar calibration (NDT) on two real scans of the blind-corner world recovers the
mount transform from a tape-measure guess."""

import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.calibration.lidar_calibration import calibrate_lidar_pair
from lbdrake.scenario import load_scenario


def test_calibration_recovers_the_mount_transform():
    # Seed 001 §4.3: a Pandar40 high at the back, a Pandar20B low at the front, NDT from a
    # tape-measure guess with no rotation.
    s = load_scenario(
        SCENARIOS / "blind_corner.yaml",
        "condition_1",
        [
            "ego.cruise_speed_mps: 0.0",
            "ego.start_s_m: 2.0",
            "agents: []",
            "ego.lidars: [{name: p40, preset: Pandar40, mount: {xyz: [-0.2, 0.0, 0.8]}}, "
            "{name: p20, preset: Pandar20B, mount: {xyz: [0.3, 0.05, 0.35], rpy_deg: [0.5, 2.0, 1.5]}}]",
        ],
    )
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    sim.AdvanceTo(0.06)
    p40, p20 = (lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx)) for lidar in built.lidars)
    X_true = built.lidars[0].X_BS.inverse() @ built.lidars[1].X_BS
    result = calibrate_lidar_pair(p20.xyz, p40.xyz, RigidTransform([0.5, 0.0, -0.5]))
    err = X_true.inverse() @ result.X_TS
    assert np.linalg.norm(err.translation()) < 0.02
    assert math.degrees(err.rotation().ToAngleAxis().angle()) < 0.2
