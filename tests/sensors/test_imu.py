"""The strapdown IMU (lbdrake/sensors/imu.py) through its ports: presets, kinematics, noise, seeds."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from conftest import SCENARIOS
from lbdrake.errors import ScenarioError
from lbdrake.scenario import load_scenario
from lbdrake.sensors.imu import IMU_GRADES, G, Imu, ImuConfig, add_imu
from lbdrake.sensors.lidar import MountConfig

GARAGE = SCENARIOS / "parking_garage.yaml"
SEED = 11  # the garage scenario's seed


def _imu_at_rest(config: ImuConfig, seed: int = SEED, index: int = 0):
    """A lone Imu reading a body at rest: its true-signal inputs fixed to +g up (the specific
    force at rest, z up) and no rotation. The path from the plant is in the tests below."""
    imu = Imu(config, seed=seed, index=index)
    ctx = imu.CreateDefaultContext()
    imu.GetInputPort("specific_force").FixValue(ctx, [0.0, 0.0, G])
    imu.GetInputPort("angular_velocity").FixValue(ctx, np.zeros(3))
    return imu, ctx


def _samples(imu, ctx, n: int) -> np.ndarray:
    """n samples through the forced update (each one a new sample: the counter advances)."""
    out = np.empty((n, 7))
    port = imu.GetOutputPort("measurement")
    for k in range(n):
        imu.ExecuteForcedEvents(ctx)
        out[k] = port.Eval(ctx)
    return out


def test_stationary_imu_reads_minus_g_and_its_noise_matches_the_density():
    cfg = ImuConfig(grade="tactical", rate_hz=200, turn_on_bias=False, bias_random_walk=False)
    spec = IMU_GRADES["tactical"]
    seconds = 300
    m = _samples(*_imu_at_rest(cfg), 200 * seconds)[:, :6]  # 300 s at 200 Hz
    # f = -g, z up; the mean of white noise over T seconds scatters with density / sqrt(T):
    # 5 of those standard errors.
    np.testing.assert_allclose(
        m[:, :3].mean(axis=0), [0.0, 0.0, G], atol=5 * spec.accel_noise_density / math.sqrt(seconds)
    )
    assert np.abs(m[:, 3:].mean(axis=0)).max() < 5 * spec.gyro_noise_density / math.sqrt(seconds)
    # 1-s averages scatter with sigma = noise density / sqrt(1 s). The SD of 300 of them has a
    # relative standard error of 1 / sqrt(2 * 299) = 4.1 %: 10 % is about 2.4 of those.
    avg = m.reshape(seconds, 200, 6).mean(axis=1)
    sd = avg.std(axis=0)
    assert sd[:3] == pytest.approx([spec.accel_noise_density] * 3, rel=0.10)
    assert sd[3:] == pytest.approx([spec.gyro_noise_density] * 3, rel=0.10)


def test_imu_presets_follow_seed_002():
    nav, tac = IMU_GRADES["navigation"], IMU_GRADES["tactical"]
    deg_h, deg_sqrt_h = math.radians(1) / 3600, math.radians(1) / 60
    assert tac.gyro_bias_sigma == pytest.approx(0.8 * deg_h)
    assert tac.gyro_noise_density == pytest.approx(0.06 * deg_sqrt_h)
    assert tac.accel_bias_sigma == pytest.approx(12e-6 * G)
    assert tac.accel_noise_density == pytest.approx(0.025 / 60)
    assert nav.gyro_bias_sigma == pytest.approx(0.002 * deg_h) and nav.accel_noise_density == pytest.approx(0.0004 / 60)
    assert IMU_GRADES["consumer"].gyro_bias_sigma == pytest.approx(2.0 * deg_h)  # seed 000 N300


def test_same_seed_gives_the_same_noise_and_another_seed_or_imu_index_another():
    cfg = ImuConfig(grade="consumer", turn_on_bias=True, bias_random_walk=True)
    n = 400
    a = _samples(*_imu_at_rest(cfg, seed=5), n)
    b = _samples(*_imu_at_rest(cfg, seed=5), n)
    c = _samples(*_imu_at_rest(cfg, seed=6), n)
    d = _samples(*_imu_at_rest(cfg, seed=5, index=1), n)
    np.testing.assert_array_equal(a, b)
    truth = np.array([0.0, 0.0, G, 0.0, 0.0, 0.0])
    for other in (c, d):
        # Independent white noise: the sample correlation of two sequences of n draws scatters
        # with 1 / sqrt(n); an identical or shifted copy would sit near 1.
        for axis in range(6):
            ea, eo = a[:, axis] - truth[axis], other[:, axis] - truth[axis]
            ea, eo = ea - ea.mean(), eo - eo.mean()
            corr = float(ea @ eo / np.sqrt((ea @ ea) * (eo @ eo)))
            assert abs(corr) < 4 / math.sqrt(n), f"axis {axis}: correlation {corr:.3f}"


def test_stamps_and_sample_period_follow_the_rate():
    cfg = ImuConfig(rate_hz=400.0)
    imu, ctx = _imu_at_rest(cfg)
    assert imu.period_s == pytest.approx(1 / 400.0)
    assert imu.GetOutputPort("measurement").Eval(ctx)[6] == -1.0  # no sample yet
    ctx.SetTime(0.0125)
    imu.ExecuteForcedEvents(ctx)
    assert imu.GetOutputPort("measurement").Eval(ctx)[6] == 0.0125  # stamped with its time


def test_ideal_imu_on_a_spinning_body_in_free_fall_reads_the_centripetal_force_and_the_rate():
    """A cube (isotropic inertia: no angular acceleration) spins at w in free fall: its origin
    accelerates at g, so the only specific force at a mount r off the origin is the centripetal
    w x (w x r); the gyro reads w. Both in the IMU frame (mount yawed by 90 deg)."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    body = plant.AddRigidBody("cube", SpatialInertia.SolidBoxWithMass(2.0, 0.3, 0.3, 0.3))
    # The IMU models gravity as G (9.80665); the plant's default is 9.81. Use the IMU's here, so
    # that free fall reads exactly the centripetal term.
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -G])
    plant.Finalize()
    r_B = np.array([0.4, -0.2, 0.1])
    cfg = ImuConfig(noise_scale=0.0, mount=MountConfig(xyz=list(r_B), rpy_deg=[0.0, 0.0, 90.0]))
    imu = add_imu(builder, plant, cfg, body, seed=1)
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    R_WB = RotationMatrix.MakeXRotation(0.3) @ RotationMatrix.MakeZRotation(-0.7)
    plant.SetFreeBodyPose(pctx, body, RigidTransform(R_WB, [1.0, 2.0, 3.0]))
    w_W = np.array([0.5, -1.0, 2.0])
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(w_W, [0.3, 0.0, -1.0]))  # parent: world
    ictx = imu.GetMyMutableContextFromRoot(ctx)
    imu.ExecuteForcedEvents(ictx)
    meas = imu.GetOutputPort("measurement").Eval(ictx)
    R_WI = R_WB.matrix() @ RotationMatrix.MakeZRotation(math.pi / 2).matrix()
    p_BI_W = R_WB.matrix() @ r_B
    np.testing.assert_allclose(meas[:3], R_WI.T @ np.cross(w_W, np.cross(w_W, p_BI_W)), atol=1e-9)
    np.testing.assert_allclose(meas[3:6], R_WI.T @ w_W, atol=1e-12)
    np.testing.assert_allclose(imu.GetOutputPort("true_measurement").Eval(ictx), meas[:6], atol=1e-12)


def test_imu_on_a_tilted_body_at_rest_reads_minus_g_in_its_own_frame():
    """A body welded to the world, tilted, the IMU mounted rolled and yawed on it: at rest the
    accelerometer reads -g (up, +G) rotated into the IMU frame, f = R_WI^T [0, 0, G]; the gyro 0."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
    body = plant.AddRigidBody("base", SpatialInertia.SolidBoxWithMass(1.0, 0.2, 0.2, 0.2))
    R_WB = RotationMatrix.MakeYRotation(0.4) @ RotationMatrix.MakeZRotation(1.1)
    plant.WeldFrames(plant.world_frame(), body.body_frame(), RigidTransform(R_WB, [2.0, -1.0, 0.5]))
    plant.Finalize()
    cfg = ImuConfig(noise_scale=0.0, mount=MountConfig(xyz=[0.3, 0.1, 0.2], rpy_deg=[20.0, 0.0, -35.0]))
    imu = add_imu(builder, plant, cfg, body, seed=1)
    diagram = builder.Build()
    ictx = imu.GetMyMutableContextFromRoot(diagram.CreateDefaultContext())
    imu.ExecuteForcedEvents(ictx)
    meas = imu.GetOutputPort("measurement").Eval(ictx)
    R_WI = R_WB.matrix() @ RotationMatrix(RollPitchYaw(np.radians([20.0, 0.0, -35.0]))).matrix()
    np.testing.assert_allclose(meas[:3], R_WI.T @ [0.0, 0.0, G], atol=1e-12)
    assert np.linalg.norm(meas[:3]) == pytest.approx(G, abs=1e-12) and meas[2] < G  # tilted: not all on z
    np.testing.assert_allclose(meas[3:6], 0.0, atol=1e-15)


def test_bad_imu_rate_names_the_field():
    with pytest.raises(ScenarioError, match=r"ego\.imu\.rate_hz"):
        load_scenario(GARAGE, "garage_drive", ["ego.imu.rate_hz: 50"])
