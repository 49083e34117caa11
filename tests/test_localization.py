"""Localization stack: IMU, GNSS, prior map, scan matcher, EKF (seeds 000, 001, 002)."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator

from conftest import DIAGRAMS
from lbdrake.builder import build
from lbdrake.estimation.ekf import CHI2_025, CHI2_975, Ekf, EkfConfig, skew, so3_exp
from lbdrake.estimation.scan_matcher import register
from lbdrake.scenario import ScenarioError, load_scenario
from lbdrake.sensors.imu import G, IMU_GRADES
from lbdrake.sim.runner import simulate

GARAGE = DIAGRAMS / "parking_garage.yaml"


def _at_rest(*extra, x0=10.0, scenario="garage_drive"):
    s = load_scenario(GARAGE, scenario, ["ego.cruise_speed_mps: 0.0", "localization: ekf_passive",
                                         f"ego.path: [[{x0}, -2.0], [36.0, -2.0]]", "ego.start_s_m: 0.3", *extra])
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    return s, built, sim, ctx


def test_stationary_imu_reads_minus_g_and_its_noise_matches_the_density():
    s, built, sim, ctx = _at_rest("ego.imu: {grade: tactical, rate_hz: 200, turn_on_bias: false, bias_random_walk: false}")
    imu = built.localization.imu
    ictx = imu.GetMyMutableContextFromRoot(ctx)
    spec = IMU_GRADES["tactical"]
    samples = []
    for _ in range(200 * 300):                 # 300 s at 200 Hz, through the forced update
        imu.ExecuteForcedEvents(ictx)
        samples.append(imu.GetOutputPort("measurement").Eval(ictx)[:6].copy())
    m = np.array(samples)
    np.testing.assert_allclose(m[:, :3].mean(axis=0), [0.0, 0.0, G], atol=1e-3)   # f = -g, z up
    assert np.abs(m[:, 3:].mean(axis=0)).max() < 1e-4
    # 1-s averages scatter with sigma = noise density / sqrt(1 s).
    avg = m.reshape(300, 200, 6).mean(axis=1)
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
    assert IMU_GRADES["consumer"].gyro_bias_sigma == pytest.approx(2.0 * deg_h)      # seed 000 N300


def test_gnss_zones_outage_and_multipath():
    s, built, sim, ctx = _at_rest("gnss.sigma_horizontal_m: 0.01", x0=10.0)
    gnss = built.localization.gnss
    gctx = gnss.GetMyMutableContextFromRoot(ctx)
    gnss.ExecuteForcedEvents(gctx)
    assert gnss.GetOutputPort("fix").Eval(gctx)[3] == 0.0                  # inside the car park
    s, built, sim, ctx = _at_rest("gnss.sigma_horizontal_m: 0.01", x0=-15.0)
    gnss = built.localization.gnss
    gctx = gnss.GetMyMutableContextFromRoot(ctx)
    gnss.ExecuteForcedEvents(gctx)
    fix = gnss.GetOutputPort("fix").Eval(gctx)
    X = built.plant.EvalBodyPoseInWorld(built.plant.GetMyContextFromRoot(ctx), built.ego.body)
    assert fix[3] == 1.0
    assert fix[:2] - X.translation()[:2] == pytest.approx([0.8, -0.5], abs=0.15)    # multipath bias


@pytest.mark.parametrize("method", ["ndt_icp", "icp_plane", "gicp"])
def test_matcher_recovers_a_known_offset(method):
    s, built, sim, ctx = _at_rest(x0=12.0)
    sim.AdvanceTo(0.11)
    lidar = built.lidars[0]
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    X_WB = built.plant.EvalBodyPoseInWorld(built.plant.GetMyContextFromRoot(ctx), built.ego.body)
    pts = scan.xyz.astype(float) @ lidar.X_BS.rotation().matrix().T + lidar.X_BS.translation()
    offset = RigidTransform(RollPitchYaw(0, 0, math.radians(3.0)), [0.3 / math.sqrt(2), 0.3 / math.sqrt(2), 0])
    r = register(pts, built.localization.matcher.map_index, X_WB @ offset, s.scan_matcher, method)
    err = X_WB.inverse() @ r.X_WB
    assert not r.rejected
    assert np.linalg.norm(err.translation()) < 0.01
    assert math.degrees(err.rotation().ToAngleAxis().angle()) < 0.1


def test_map_that_does_not_cover_the_path_is_rejected_before_the_run():
    with pytest.raises(ScenarioError, match="prior_map.*does not cover"):
        build(load_scenario(GARAGE, "garage_drive", ["ego.path: [[-22.0, -2.0], [90.0, -2.0]]"]))


@pytest.mark.parametrize("override,field", [
    ("scan_matcher.method: bogus", "scan_matcher.method"),
    ("ego.imu.rate_hz: 50", "ego.imu.rate_hz"),
    ("gnss.zones: [{name: flat, box: [0, 0, 0, 10]}]", "gnss.zones[0].box"),
    ("localization: psychic", "localization"),
])
def test_bad_localization_input_names_the_field(override, field):
    with pytest.raises(ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(GARAGE, "garage_drive", [override])


# -- EKF through its ports on a synthetic drive ------------------------------------------------


class _CircleDrive:
    """Planar circle at speed v, yaw rate w: truth and the ideal IMU signals."""

    def __init__(self, v=1.5, w=0.2):
        self.v, self.w = v, w

    def truth(self, t):
        yaw = self.w * t
        r = self.v / self.w
        p = np.array([r * math.sin(yaw), r * (1 - math.cos(yaw)), 0.0])
        v = self.v * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        return p, v, RotationMatrix.MakeZRotation(yaw).matrix()

    def imu(self):
        return np.array([0.0, self.v * self.w, G]), np.array([0.0, 0.0, self.w])


def _run_ekf(seconds, grade="tactical", p0_error=(0.0, 0.0), pose_sigma=(0.02, 0.002), outlier_at=None,
             seed=0, nhc=False, rate=200.0):
    drive = _CircleDrive()
    spec = IMU_GRADES[grade]
    rng = np.random.default_rng(seed)
    cfg = EkfConfig(use_gnss=False, use_nonholonomic=nhc)
    p_init, v_init, R_init = drive.truth(0.0)
    X0 = RigidTransform(RotationMatrix(R_init), p_init + np.array([*p0_error, 0.0]))
    ekf = Ekf(cfg, grade, rate, X0, v_init)
    ctx = ekf.CreateDefaultContext()
    ekf.GetInputPort("gnss").FixValue(ctx, [0, 0, 0, 0, 1, 1, -1.0])
    dt = 1.0 / rate
    b_a = rng.normal(0, spec.accel_bias_sigma, 3)
    b_g = rng.normal(0, spec.gyro_bias_sigma, 3)
    f0, w0 = drive.imu()
    scan = np.array([-1.0, 0, 0, 0, 0, 0, 0, 0])
    cov = np.diag([pose_sigma[0] ** 2] * 3 + [pose_sigma[1] ** 2] * 3)
    ekf.GetInputPort("scan_covariance").FixValue(ctx, cov.ravel())
    nees, nis, counts = [], [], None
    for k in range(int(seconds * rate)):
        t = k * dt
        ctx.SetTime(t)
        b_a += rng.normal(0, spec.accel_bias_random_walk * math.sqrt(dt), 3)
        b_g += rng.normal(0, spec.gyro_bias_random_walk * math.sqrt(dt), 3)
        f = f0 + b_a + rng.normal(0, spec.accel_noise_density / math.sqrt(dt), 3)
        w = w0 + b_g + rng.normal(0, spec.gyro_noise_density / math.sqrt(dt), 3)
        ekf.GetInputPort("imu").FixValue(ctx, [*f, *w, t - dt])
        if k % int(rate / 10) == 0 and k > 0:
            p, _, R = drive.truth(t)
            dp = rng.normal(0, pose_sigma[0], 3)
            dth = rng.normal(0, pose_sigma[1], 3)
            if outlier_at is not None and abs(t - outlier_at) < 1e-9:
                dp = np.array([2.0, 0.0, 0.0])
            Rm = R @ so3_exp(dth)
            scan = np.array([t, 1.0, *(p + dp), *RollPitchYaw(RotationMatrix(Rm)).vector()])
        ekf.GetInputPort("scan_pose").FixValue(ctx, scan)
        before = ekf.GetOutputPort("innovation").Eval(ctx)[4:6].copy()
        ekf.ExecuteForcedEvents(ctx)
        inn = ekf.GetOutputPort("innovation").Eval(ctx)
        if inn[4] > before[0]:
            nis.append((inn[0], int(inn[1])))
        if k % 20 == 0:
            x = ekf.GetOutputPort("state").Eval(ctx)
            P = ekf.GetOutputPort("covariance").Eval(ctx).reshape(15, 15)
            p, v, R = drive.truth(t)               # the update at t brings the estimate to t
            R_est = Ekf.rotation(x)
            from lbdrake.estimation.ekf import so3_log
            # Estimate minus truth throughout (the attitude as Log(R_true^T R_est)), so that the
            # cross-covariances apply with the right signs.
            e = np.concatenate([x[0:3] - p, x[3:6] - v, so3_log(R.T @ R_est)])
            nees.append(float(e @ np.linalg.solve(P[:9, :9], e)))
        counts = inn[4:8]
    x = ekf.GetOutputPort("state").Eval(ctx)
    p, _, _ = drive.truth(seconds)
    return np.array(nees), nis, counts, x[0:3] - p


def test_ekf_converges_from_a_wrong_start_with_ideal_measurements():
    _, _, counts, err = _run_ekf(10.0, p0_error=(0.15, -0.1), pose_sigma=(0.005, 0.0005))
    assert np.linalg.norm(err) < 0.01
    assert counts[0] > 90 and counts[1] <= 2      # a 0.999 gate may reject one in a thousand


def test_ekf_gates_a_2_m_outlier_and_keeps_going():
    _, _, counts, err = _run_ekf(6.0, outlier_at=3.0)
    assert counts[1] == 1                     # exactly the outlier was rejected
    assert np.linalg.norm(err) < 0.05


def test_ekf_is_consistent_nees_and_nis_within_95_percent_bounds():
    nees, nis, counts, _ = _run_ekf(60.0, seed=3)
    lo, hi = CHI2_025[8], CHI2_975[8]               # 9 dof: position, velocity, attitude
    inside = np.mean((nees > lo) & (nees < hi))
    assert inside >= 0.90, f"NEES inside the 95 % bounds in {inside:.0%} of steps"
    nis_v = np.array([v for v, d in nis])
    lo6, hi6 = CHI2_025[5], CHI2_975[5]
    inside_nis = np.mean((nis_v > lo6) & (nis_v < hi6))
    assert inside_nis >= 0.90, f"NIS inside the 95 % bounds in {inside_nis:.0%} of updates"


def test_garage_drive_short_on_the_ekf():
    o = simulate(load_scenario(GARAGE, "garage_drive", ["simulation.duration_s: 16"])).outcome
    assert not o.collision
