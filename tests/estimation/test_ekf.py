"""The error-state INS EKF (lbdrake/estimation/ekf.py) through its ports, on synthetic drives."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from conftest import SCENARIOS
from lbdrake.errors import ScenarioError
from lbdrake.estimation.ekf import CHI2_025, CHI2_975, Ekf, EkfConfig, EkfInnovation, so3_exp, so3_log
from lbdrake.scenario import load_scenario
from lbdrake.sensors.imu import IMU_GRADES, G

GARAGE = SCENARIOS / "parking_garage.yaml"
NO_FIX = [0, 0, 0, 0, 1, 1, -1.0]  # gnss port: never a valid fix
NO_SCAN = [-1.0, 0, 0, 0, 0, 0, 0, 0]  # scan_pose port: stamp -1, no match yet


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


def _nees(ekf, ctx, drive, t):
    x = ekf.GetOutputPort("state").Eval(ctx)
    P = ekf.GetOutputPort("covariance").Eval(ctx).reshape(15, 15)
    p, v, R = drive.truth(t)  # the update at t brings the estimate to t
    # Estimate minus truth throughout (the attitude as Log(R_true^T R_est)), so that the
    # cross-covariances apply with the right signs.
    e = np.concatenate([x[0:3] - p, x[3:6] - v, so3_log(R.T @ Ekf.rotation(x))])
    return float(e @ np.linalg.solve(P[:9, :9], e))


def _run_ekf(
    seconds,
    grade="tactical",
    p0_error=(0.0, 0.0),
    pose_sigma=(0.02, 0.002),
    outlier_at=None,
    seed=0,
    nhc=False,
    rate=200.0,
):
    """Returns (NEES samples, [(scan NIS, dof)] of accepted scans, the final EkfInnovation,
    final position error)."""
    drive = _CircleDrive()
    spec = IMU_GRADES[grade]
    rng = np.random.default_rng(seed)
    cfg = EkfConfig(use_gnss=False, use_nonholonomic=nhc)
    p_init, v_init, R_init = drive.truth(0.0)
    X0 = RigidTransform(RotationMatrix(R_init), p_init + np.array([*p0_error, 0.0]))
    ekf = Ekf(cfg, grade, rate, X0, v_init)
    ctx = ekf.CreateDefaultContext()
    ekf.GetInputPort("gnss").FixValue(ctx, NO_FIX)
    dt = 1.0 / rate
    b_a = rng.normal(0, spec.accel_bias_sigma, 3)
    b_g = rng.normal(0, spec.gyro_bias_sigma, 3)
    f0, w0 = drive.imu()
    scan = np.array(NO_SCAN)
    cov = np.diag([pose_sigma[0] ** 2] * 3 + [pose_sigma[1] ** 2] * 3)
    ekf.GetInputPort("scan_covariance").FixValue(ctx, cov.ravel())
    innovation = ekf.GetOutputPort("innovation")
    nees, nis = [], []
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
        accepted_before = EkfInnovation(innovation.Eval(ctx)).scan_accepted
        ekf.ExecuteForcedEvents(ctx)
        inn = EkfInnovation(innovation.Eval(ctx).copy())
        if inn.scan_accepted > accepted_before:
            nis.append((inn.scan_nis, int(inn.scan_dof)))
        if k % 20 == 0:
            nees.append(_nees(ekf, ctx, drive, t))
    x = ekf.GetOutputPort("state").Eval(ctx)
    p, _, _ = drive.truth(seconds)
    return np.array(nees), nis, inn, x[0:3] - p


def test_ekf_converges_from_a_wrong_start_with_ideal_measurements():
    _, _, inn, err = _run_ekf(10.0, p0_error=(0.15, -0.1), pose_sigma=(0.005, 0.0005))
    assert np.linalg.norm(err) < 0.01
    # 99 scans at 10 Hz after t = 0; a 0.999 gate may reject one in a thousand.
    assert inn.scan_accepted > 90 and inn.scan_gated <= 2
    assert inn.scan_accepted + inn.scan_gated == 99
    assert inn.scan_dof == 6  # scan_update "pose": position + attitude


def test_ekf_gates_a_2_m_outlier_and_keeps_going():
    _, _, inn, err = _run_ekf(6.0, outlier_at=3.0)
    assert inn.scan_gated == 1  # exactly the outlier was rejected
    assert inn.scan_accepted == 6.0 * 10 - 1 - 1  # every other scan (10 Hz, after t = 0) was used
    assert np.linalg.norm(err) < 0.05


def test_ekf_is_consistent_nees_and_nis_within_95_percent_bounds():
    nees, nis, _, _ = _run_ekf(60.0, seed=3)
    lo, hi = CHI2_025[8], CHI2_975[8]  # 9 dof: position, velocity, attitude
    inside = np.mean((nees > lo) & (nees < hi))
    assert inside >= 0.90, f"NEES inside the 95 % bounds in {inside:.0%} of steps"
    assert all(d == 6 for _, d in nis)
    nis_v = np.array([v for v, d in nis])
    lo6, hi6 = CHI2_025[5], CHI2_975[5]
    inside_nis = np.mean((nis_v > lo6) & (nis_v < hi6))
    assert inside_nis >= 0.90, f"NIS inside the 95 % bounds in {inside_nis:.0%} of updates"


def test_without_scan_or_gnss_updates_the_position_covariance_grows_as_an_ins_does():
    """Pure IMU propagation at rest (no scan, no fix, no non-holonomic constraint): the position
    covariance only grows, and at T it is what the initial uncertainties give through the
    strapdown error model: sigma_p^2 + (sigma_v T)^2 + (g sigma_tilt T^2 / 2)^2 per horizontal
    axis (an initial tilt makes gravity leak into the horizontal acceleration)."""
    rate, seconds = 200.0, 10.0
    cfg = EkfConfig(use_gnss=False, use_nonholonomic=False)
    ekf = Ekf(cfg, "tactical", rate, RigidTransform(), [0.0, 0.0, 0.0])
    ctx = ekf.CreateDefaultContext()
    ekf.GetInputPort("gnss").FixValue(ctx, NO_FIX)
    ekf.GetInputPort("scan_pose").FixValue(ctx, NO_SCAN)
    ekf.GetInputPort("scan_covariance").FixValue(ctx, np.eye(6).ravel())
    dt = 1.0 / rate
    traces = []
    for k in range(1, int(seconds * rate) + 1):
        ctx.SetTime(k * dt)
        ekf.GetInputPort("imu").FixValue(ctx, [0.0, 0.0, G, 0.0, 0.0, 0.0, (k - 1) * dt])  # at rest
        ekf.ExecuteForcedEvents(ctx)
        P = ekf.GetOutputPort("covariance").Eval(ctx).reshape(15, 15)
        traces.append(np.trace(P[:3, :3]))
    assert np.all(np.diff(traces) > 0), "the position covariance shrank without a measurement"
    inn = EkfInnovation(ekf.GetOutputPort("innovation").Eval(ctx))
    assert inn.scan_accepted == inn.scan_gated == inn.gnss_accepted == inn.gnss_gated == 0
    # The discrete strapdown (p += v dt) sums the tilt-induced velocity, k g theta dt, over the
    # steps: g theta dt^2 N (N - 1) / 2 = g theta T (T - dt) / 2.
    tilt = math.radians(cfg.initial_tilt_sigma_deg)
    expected = (
        cfg.initial_position_sigma_m**2
        + (cfg.initial_velocity_sigma_mps * seconds) ** 2
        + (G * tilt * seconds * (seconds - dt) / 2) ** 2
    )
    # The tactical grade's biases and white noise add a few 1e-4 m^2 to these ~19 m^2 (gyro
    # ARW: g^2 N_g^2 T^5 / 20 = 1.5e-4 m^2, the largest): well inside 0.1 %.
    assert P[0, 0] == pytest.approx(expected, rel=1e-3)
    assert P[1, 1] == pytest.approx(expected, rel=1e-3)


def test_bad_localization_mode_names_the_field():
    with pytest.raises(ScenarioError, match="localization"):
        load_scenario(GARAGE, "garage_drive", ["localization: psychic"])
