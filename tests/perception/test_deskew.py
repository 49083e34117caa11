"""Deskew through its ports and as a function: a lidar driving at v smears a wall by v / f, and
deskewing with the vehicle's twist removes it; a yawing sensor's point turns back by the yaw rate
times its lag."""

import math

import numpy as np
import pytest
from lidar_scenes import first_scan, lidar_rig
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box
from pydrake.math import RigidTransform

from lbdrake.messages import LidarScan
from lbdrake.perception.deskew import Deskew, deskew, sensor_twist
from lbdrake.sensors.lidar import LidarConfig, MountConfig


def _cfg(**kw):
    kw.setdefault("mount", MountConfig(xyz=[0, 0, 0], rpy_deg=[0, 0, 0]))
    return LidarConfig(**kw)


def test_motion_distortion_is_v_over_f_and_deskew_removes_it():
    v = 10.0
    cfg = _cfg(range_noise=False, scan_start_azimuth_deg=0.0, slices_per_revolution=72)
    wall = [("wall", Box(0.2, 60.0, 20.0), RigidTransform([20.1, 0, 0]))]  # face x = 20
    sim, lidar, mover = lidar_rig(cfg, wall, v=(v, 0.0, 0.0))
    scan = first_scan(sim, lidar)
    f = lidar.spec.rotation_rate_hz
    x = scan.xyz[:, 0].astype(float)
    # Raw: each point in the sensor frame at its own firing time, 20 - v t from the face.
    smear = x.max() - x.min()
    assert smear == pytest.approx(v / f, rel=0.1)
    x_end = 20.0 - mover.pose(scan.stamp + scan.period_s).translation()[0]
    raw_error = np.mean(np.abs(x - x_end))
    omega, v_S = sensor_twist([0, 0, 0, v, 0, 0], lidar.X_BS)
    fixed = deskew(scan, omega, v_S)
    error = np.mean(np.abs(fixed.xyz[:, 0] - x_end))
    assert error <= 0.1 * raw_error
    assert fixed.xyz[:, 0].max() - fixed.xyz[:, 0].min() < 0.1 * smear


def test_deskew_system_through_its_ports_with_rotation():
    # Yawing in place: a point fired a quarter period before the end moves by -yaw_rate * T/4.
    T, wz = 0.1, 2.0
    scan = LidarScan(
        sensor="s",
        stamp=0.0,
        xyz=np.array([[5.0, 0.0, 0.0]], np.float32),
        intensity=np.ones(1, np.float32),
        ring=np.zeros(1, np.uint16),
        time=np.array([0.75 * T], np.float32),
        range=np.array([5.0], np.float32),
        period_s=T,
    )
    sys = Deskew(RigidTransform())
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(scan))
    sys.GetInputPort("ego_state").FixValue(ctx, [0, 0, 0, 0, 0, wz])
    out = sys.GetOutputPort("scan").Eval(ctx)
    ang = -wz * 0.25 * T
    np.testing.assert_allclose(out.xyz[0], [5 * math.cos(ang), 5 * math.sin(ang), 0.0], atol=1e-5)
