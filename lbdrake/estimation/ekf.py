"""Error-state INS EKF, 15 states: position, velocity, attitude, accelerometer bias, gyro bias.

Nominal state (world frame W, body frame B): p_WB, v_WB, q_WB, b_a, b_g. Strapdown mechanization
at the IMU rate; error state dx = [dp, dv, dtheta (body frame), db_a, db_g] with
    dp' = dv,   dv' = -R [f - b_a]x dtheta - R db_a,   dtheta' = -[w - b_g]x dtheta - db_g,
and bias random walks. Updates, each with Mahalanobis gating (chi-square at ``gate_probability``)
and the Joseph-form covariance update (seed 001 table 2.1):
* scan-matcher pose (position and full attitude, or position and heading), with the matcher's
  covariance, applied at the scan's time through a short history of nominal poses;
* GNSS position when a valid fix arrives;
* non-holonomic constraint: no lateral or vertical velocity at the rear axle (a ground vehicle).
Rejected (gated) measurements are counted and the filter coasts on the IMU. After
``reset_after_rejections`` scan matches in a row are rejected, the filter is what is wrong (an
IMU fault, a drift its bias states did not follow: every later match would be rejected too and
it would never come back): it re-initialises position and attitude from the match, with the
match's covariance, and counts the reset (Autoware's "consecutive rejections" rule).
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import LeafSystem

from lbdrake.errors import ScenarioError
from lbdrake.sensors.imu import IMU_GRADES, G

# chi-square quantiles (dof 1..6): 0.999 for gating; 0.025 / 0.975 for consistency checks.
CHI2_999 = (10.828, 13.816, 16.266, 18.467, 20.515, 22.458)
CHI2_025 = (0.000982, 0.0506, 0.216, 0.484, 0.831, 1.237, 1.690, 2.180, 2.700)
CHI2_975 = (5.024, 7.378, 9.348, 11.143, 12.833, 14.449, 16.013, 17.535, 19.023)

_HIST = 64  # nominal poses kept for delayed measurements (at the IMU rate)


@dc.dataclass
class EkfConfig:
    # "pose": position + full attitude from the scan matcher; "position_heading": position + yaw.
    scan_update: str = "pose"
    # False: INS/GNSS only (the scan matcher still runs, for its diagnostics).
    use_scan_matching: bool = True
    use_gnss: bool = True
    use_nonholonomic: bool = True
    # Tyres slip a little in turns (the rover: ~0.08 m/s at the rear axle at 1.5 m/s^2).
    nonholonomic_sigma_mps: float = 0.1
    nonholonomic_rate_hz: float = 20.0
    gate_probability: float = 0.999
    # Scan matches rejected in a row before the filter re-initialises its pose from the match
    # (0: never). At the 10 Hz scan rate, 5 is half a second of a filter that disagrees with
    # every match the matcher itself accepts.
    reset_after_rejections: int = 5
    # Process noise relative to the IMU grade's datasheet values.
    process_noise_scale: float = 1.0
    # Once the newest IMU sample is older than IMU_SILENT_PERIODS sample periods (a blackout or a
    # frozen IMU: the same sample again) the filter still propagates with it -- the vehicle moves
    # on, and the held sample is the best guess -- but the sample says nothing of what it does
    # now: the process noise is then that of a vehicle that may accelerate and turn by these
    # (white, per sqrt(s)), so that the covariance says the estimate is coasting and the scan
    # matches take over.
    silent_imu_accel_sigma_mps2: float = 1.5
    silent_imu_gyro_sigma_radps: float = 0.3
    # Initial uncertainty around the scenario's start pose.
    initial_position_sigma_m: float = 0.1
    initial_yaw_sigma_deg: float = 1.0
    initial_tilt_sigma_deg: float = 0.5
    initial_velocity_sigma_mps: float = 0.1
    # Minimum IMU rate the mechanization is specified for.
    min_imu_rate_hz: float = 100.0

    def validate(self, prefix: str, imu_rate_hz: float) -> None:
        if self.scan_update not in ("pose", "position_heading"):
            raise ScenarioError(f"field '{prefix}.scan_update': 'pose' or 'position_heading'")
        if not imu_rate_hz >= self.min_imu_rate_hz:
            raise ScenarioError(
                f"field 'ego.imu.rate_hz': {imu_rate_hz} Hz is below the EKF's {self.min_imu_rate_hz} Hz"
            )
        if self.gate_probability != 0.999:
            raise ScenarioError(f"field '{prefix}.gate_probability': only 0.999 is tabulated")
        if not 0 <= self.reset_after_rejections <= 1000:
            raise ScenarioError(
                f"field '{prefix}.reset_after_rejections': scan matches in a row, 0 (never) .. 1000, "
                f"got {self.reset_after_rejections!r}"
            )
        for name in (
            "nonholonomic_sigma_mps",
            "nonholonomic_rate_hz",
            "process_noise_scale",
            "initial_position_sigma_m",
            "initial_yaw_sigma_deg",
            "initial_tilt_sigma_deg",
            "initial_velocity_sigma_mps",
        ):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0, got {getattr(self, name)!r}")
        for name, limit in (("silent_imu_accel_sigma_mps2", 100.0), ("silent_imu_gyro_sigma_radps", 10.0)):
            if not 0.0 < getattr(self, name) <= limit:  # NaN fails too
                raise ScenarioError(f"field '{prefix}.{name}': in (0, {limit:g}], got {getattr(self, name)!r}")


def skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w):
    th = np.linalg.norm(w)
    K = skew(w)
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th**2 * (K @ K)


def so3_log(R):
    c = max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0)))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-7:
        return 0.5 * v
    return th / (2 * math.sin(th)) * v


class _Layout:
    p, v, q, ba, bg = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 16)
    P = slice(16, 16 + 225)
    hist = slice(241, 241 + 8 * _HIST)
    # bookkeeping
    hist_i = 241 + 8 * _HIST
    last_scan, last_gnss, last_imu, last_nhc = hist_i + 1, hist_i + 2, hist_i + 3, hist_i + 4
    counts = slice(hist_i + 5, hist_i + 9)  # scan accepted, scan gated, gnss accepted, gnss gated
    nis = slice(hist_i + 9, hist_i + 13)  # scan NIS, its dof, gnss NIS, nhc NIS
    time = hist_i + 13  # the time the nominal state refers to
    reject_run, resets = hist_i + 14, hist_i + 15  # scan matches rejected in a row; pose resets
    size = hist_i + 16


L = _Layout

# The ``innovation`` output: the last normalised innovation squared of each update (scan, with its
# degrees of freedom; GNSS; non-holonomic constraint) and the running counts of accepted and
# Mahalanobis-gated scan and GNSS updates.
# ``imu_age_s`` and ``scan_age_s``: how old the newest IMU sample and scan-pose measurement the
# filter has were at its last update (a silent producer: its age grows).
EkfInnovation = namedview(
    "EkfInnovation",
    [
        "scan_nis",
        "scan_dof",
        "gnss_nis",
        "nhc_nis",
        "scan_accepted",
        "scan_gated",
        "gnss_accepted",
        "gnss_gated",
        "scan_resets",
        "imu_age_s",
        "scan_age_s",
    ],
)
# The IMU is silent (its sample held) once the newest sample is this many sample periods old.
IMU_SILENT_PERIODS = 3.0


class Ekf(LeafSystem):
    """Inputs ``imu`` [f (3), w (3), stamp], ``scan_pose`` [stamp, accepted, x, y, z, r, p, y],
    ``scan_covariance`` (36), ``gnss`` [x, y, z, valid, sigma_h, sigma_v, stamp].
    Outputs ``ego_state`` [x, y, yaw, vx, vy, yaw_rate] (what the controller and deskew read),
    ``pose`` [x, y, z, roll, pitch, yaw], ``state`` (16 nominal), ``covariance`` (225),
    ``innovation`` (``EkfInnovation``)."""

    def __init__(
        self,
        config: EkfConfig,
        imu_grade: str,
        imu_rate_hz: float,
        X_WB0: RigidTransform,
        v_W0,
        imu_noise_scale: float = 1.0,
        nonholonomic_point_B=(0.0, 0.0, 0.0),
        name: str = "ekf",
    ):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._dt = 1.0 / imu_rate_hz
        # Where the body has no sideways velocity: the rear axle of a car-like vehicle (the
        # body origin slips sideways in a turn by the sideslip angle).
        self._r_nhc = np.asarray(nonholonomic_point_B, float)
        spec = IMU_GRADES[imu_grade]
        self._Q = _process_noise(spec, config.process_noise_scale * max(imu_noise_scale, 1e-3), self._dt)
        x0 = _initial_state(config, spec, X_WB0, v_W0)
        self._imu = self.DeclareVectorInputPort("imu", 7)
        self._scan = self.DeclareVectorInputPort("scan_pose", 8)
        self._scan_cov = self.DeclareVectorInputPort("scan_covariance", 36)
        self._gnss = self.DeclareVectorInputPort("gnss", 7)
        self._xd = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        deps = {self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "ego_state", 6, self._calc_ego, prerequisites_of_calc=deps | {self.input_port_ticket(self._imu.get_index())}
        )
        self.DeclareVectorOutputPort("pose", 6, self._calc_pose, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort(
            "state",
            16,
            lambda ctx, o: o.SetFromVector(ctx.get_discrete_state(self._xd).value()[:16]),
            prerequisites_of_calc=deps,
        )
        self.DeclareVectorOutputPort(
            "covariance",
            225,
            lambda ctx, o: o.SetFromVector(ctx.get_discrete_state(self._xd).value()[L.P]),
            prerequisites_of_calc=deps,
        )
        self.DeclareVectorOutputPort(
            "innovation", len(EkfInnovation.get_fields()), self._calc_innovation, prerequisites_of_calc=deps
        )

    # -- helpers -----------------------------------------------------------------------------------

    @staticmethod
    def rotation(x) -> np.ndarray:
        from pydrake.common.eigen_geometry import Quaternion

        q = x[L.q]
        return RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()

    def _correct(self, x, P, r, H, R, dof_for_gate):
        """One gated Joseph-form update; returns (x, P, nis, accepted)."""
        S = H @ P @ H.T + R
        Si = np.linalg.inv(S)
        nis = float(r @ Si @ r)
        if nis > CHI2_999[dof_for_gate - 1]:
            return x, P, nis, False
        K = P @ H.T @ Si
        dx = K @ r
        IKH = np.eye(15) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T
        x = x.copy()
        x[L.p] += dx[0:3]
        x[L.v] += dx[3:6]
        Rm = self.rotation(x) @ so3_exp(dx[6:9])
        x[L.q] = RotationMatrix(Rm).ToQuaternion().wxyz()
        x[L.ba] += dx[9:12]
        x[L.bg] += dx[12:15]
        return x, 0.5 * (P + P.T), nis, True

    def _history_pose(self, x, t):
        h = x[L.hist].reshape(_HIST, 8)
        valid = h[:, 0] >= 0
        if not np.any(valid):
            return x[L.p], self.rotation(x)
        i = int(np.argmin(np.where(valid, np.abs(h[:, 0] - t), np.inf)))
        from pydrake.common.eigen_geometry import Quaternion

        q = h[i, 4:8]
        return h[i, 1:4], RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()

    # -- update --------------------------------------------------------------------------------------

    def _propagate(self, x, P, imu, t):
        """The IMU mechanization from the state's time up to t (returns x, P)."""
        cfg = self._config
        # The update at t integrates the newest IMU sample (taken at t - dt) from the state's
        # time up to t, so the estimate refers to now (before the first sample it waits).
        dt = t - x[L.time]
        R = self.rotation(x)
        silent = t - imu[6] > IMU_SILENT_PERIODS * self._dt if imu[6] >= 0 else t > IMU_SILENT_PERIODS * self._dt
        if not (dt > 0 and (imu[6] >= 0 or silent)):
            return x, P
        if imu[6] >= 0:
            f = imu[0:3] - x[L.ba]
            w = imu[3:6] - x[L.bg]
        else:
            # No sample at all yet, long after the first was due (an IMU silent from the
            # start): coast at constant velocity and attitude, the covariance growing, so
            # that the scan matches can take over instead of being gated by a filter that
            # thinks it stands still where it started.
            f, w = R.T @ np.array([0.0, 0.0, G]), np.zeros(3)
        # Specific force rotated with the mid-step attitude: plain Euler would leave the
        # velocity of a turning vehicle a constant half step behind its heading.
        a_W = R @ so3_exp(0.5 * w * dt) @ f + np.array([0.0, 0.0, -G])
        x[L.p] += x[L.v] * dt + 0.5 * a_W * dt * dt
        x[L.v] += a_W * dt
        R_new = R @ so3_exp(w * dt)
        x[L.q] = RotationMatrix(R_new).ToQuaternion().wxyz()
        Phi = np.eye(15)
        Phi[0:3, 3:6] = np.eye(3) * dt
        Phi[3:6, 6:9] = -R @ skew(f) * dt
        Phi[3:6, 9:12] = -R * dt
        Phi[6:9, 6:9] = so3_exp(-w * dt)
        Phi[6:9, 12:15] = -np.eye(3) * dt
        Q = self._Q * (dt / self._dt)
        if silent:
            Q = Q.copy()
            Q[3:6, 3:6] += np.eye(3) * cfg.silent_imu_accel_sigma_mps2**2 * dt
            Q[6:9, 6:9] += np.eye(3) * cfg.silent_imu_gyro_sigma_radps**2 * dt
        x[L.last_imu] = imu[6]
        x[L.time] = t
        return x, Phi @ P @ Phi.T + Q

    def _update(self, context, discrete_state):
        cfg = self._config
        x = context.get_discrete_state(self._xd).get_value().copy()
        P = x[L.P].reshape(15, 15)
        t = context.get_time()
        imu = self._imu.Eval(context)
        x, P = self._propagate(x, P, imu, t)
        # History of nominal poses for measurements that refer to the past.
        i = int(x[L.hist_i]) % _HIST
        h = x[L.hist].reshape(_HIST, 8)
        h[i] = [x[L.time], *x[L.p], *x[L.q]]
        x[L.hist] = h.ravel()
        x[L.hist_i] = i + 1

        scan = self._scan.Eval(context)
        if scan[0] > x[L.last_scan]:
            x[L.last_scan] = scan[0]
            if scan[1] > 0.5 and cfg.use_scan_matching:
                x, P = self._scan_update(x, P, scan, self._scan_cov.Eval(context).reshape(6, 6))
        if cfg.use_gnss:
            fix = self._gnss.Eval(context)
            if fix[6] > x[L.last_gnss]:
                x[L.last_gnss] = fix[6]
                if fix[3] > 0.5:
                    Hg = np.zeros((3, 15))
                    Hg[:, 0:3] = np.eye(3)
                    Rg = np.diag([fix[4] ** 2, fix[4] ** 2, fix[5] ** 2])
                    p_at, _ = self._history_pose(x, fix[6])
                    x, P, nis, ok = self._correct(x, P, fix[0:3] - p_at, Hg, Rg, 3)
                    x[L.nis.start + 2] = nis
                    x[L.counts.start + (2 if ok else 3)] += 1
        if cfg.use_nonholonomic and t - x[L.last_nhc] >= 1.0 / cfg.nonholonomic_rate_hz - 1e-9:
            x[L.last_nhc] = t
            Rn = self.rotation(x)
            v_B = Rn.T @ x[L.v]
            w_B = imu[3:6] - x[L.bg] if imu[6] >= 0 else np.zeros(3)
            r = self._r_nhc
            v_pt = v_B + np.cross(w_B, r)  # velocity of the no-slip point, body frame
            C = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
            Hn = np.zeros((2, 15))
            Hn[:, 3:6] = C @ Rn.T
            Hn[:, 6:9] = C @ skew(v_B)
            Hn[:, 12:15] = C @ skew(r)  # d(w x r)/d(db_g), with w = w_m - b_g
            Rn_ = np.eye(2) * cfg.nonholonomic_sigma_mps**2
            x, P, nis, _ = self._correct(x, P, -C @ v_pt, Hn, Rn_, 2)
            x[L.nis.start + 3] = nis
        x[L.P] = P.ravel()
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    def _scan_update(self, x, P, scan, cov):
        p_at, R_at = self._history_pose(x, scan[0])
        p_m = scan[2:5]
        R_m = RollPitchYaw(scan[5:8]).ToRotationMatrix().matrix()
        r_p = p_m - p_at
        r_th = so3_log(R_at.T @ R_m)
        if self._config.scan_update == "pose":
            H = np.zeros((6, 15))
            H[0:3, 0:3] = np.eye(3)
            H[3:6, 6:9] = np.eye(3)
            r, Rm, dof = np.concatenate([r_p, r_th]), cov, 6
        else:
            # Position and heading: the yaw error about the world z axis.
            Rw = self.rotation(x)
            H = np.zeros((4, 15))
            H[0:3, 0:3] = np.eye(3)
            H[3, 6:9] = Rw[2, :]  # world-z component of the body-frame angle error
            yaw_err = (R_at @ r_th)[2]
            r = np.concatenate([r_p, [yaw_err]])
            Rm = np.zeros((4, 4))
            Rm[:3, :3] = cov[:3, :3]
            Rm[3, 3] = cov[5, 5]
            dof = 4
        x, P, nis, ok = self._correct(x, P, r, H, Rm, dof)
        x[L.nis.start] = nis
        x[L.nis.start + 1] = dof
        x[L.counts.start + (0 if ok else 1)] += 1
        x[L.reject_run] = 0 if ok else x[L.reject_run] + 1
        n = self._config.reset_after_rejections
        if n and x[L.reject_run] >= n:
            x, P = self._reset_pose(x, P, p_m, R_m, cov, p_at, R_at)
        return x, P

    def _reset_pose(self, x, P, p_m, R_m, cov, p_at, R_at):
        """Position and attitude from the scan match (moved on from its time by what the filter
        has integrated since), their covariance the match's, cross terms dropped; velocity and
        bias uncertainty inflated so that they are learned again."""
        x = x.copy()
        x[L.p] = x[L.p] + (p_m - p_at)
        R_now = self.rotation(x) @ (R_at.T @ R_m)
        x[L.q] = RotationMatrix(R_now).ToQuaternion().wxyz()
        P = P.copy()
        keep = np.diag(P).copy()
        P[:] = 0.0
        P[np.arange(15), np.arange(15)] = keep
        P[0:3, 0:3] = cov[0:3, 0:3]
        P[6:9, 6:9] = cov[3:6, 3:6]
        P[3:6, 3:6] += np.eye(3) * self._config.initial_velocity_sigma_mps**2
        x[L.reject_run] = 0
        x[L.resets] += 1
        return x, P

    # -- outputs ---------------------------------------------------------------------------------------

    def _calc_ego(self, context, output):
        x = context.get_discrete_state(self._xd).get_value()
        R = self.rotation(x)
        imu = self._imu.Eval(context)
        w_W = R @ (imu[3:6] - x[L.bg]) if imu[6] >= 0 else np.zeros(3)
        output.SetFromVector([x[0], x[1], math.atan2(R[1, 0], R[0, 0]), x[3], x[4], w_W[2]])

    def _calc_pose(self, context, output):
        x = context.get_discrete_state(self._xd).get_value()
        output.SetFromVector([*x[L.p], *RollPitchYaw(RotationMatrix(self.rotation(x))).vector()])

    def _calc_innovation(self, context, output):
        x = context.get_discrete_state(self._xd).get_value()
        now = x[L.time]
        output.SetFromVector(
            np.concatenate([x[L.nis], x[L.counts], [x[L.resets], now - x[L.last_imu], now - x[L.last_scan]]])
        )


def _process_noise(spec, k: float, dt: float) -> np.ndarray:
    """Q per IMU step from the grade's noise densities and bias random walks (scaled by k)."""
    Q = np.diag(
        np.concatenate(
            [
                np.zeros(3),
                np.full(3, (k * spec.accel_noise_density) ** 2 * dt),
                np.full(3, (k * spec.gyro_noise_density) ** 2 * dt),
                np.full(3, (k * spec.accel_bias_random_walk) ** 2 * dt),
                np.full(3, (k * spec.gyro_bias_random_walk) ** 2 * dt),
            ]
        )
    )
    # A floor on attitude and velocity noise keeps an ideal IMU's filter from locking up.
    Q[3:9, 3:9] += np.eye(6) * 1e-12
    return Q


def _initial_state(c: "EkfConfig", spec, X_WB0: RigidTransform, v_W0) -> np.ndarray:
    """The discrete state at the start: the initial pose and velocity, P0 from the config's
    initial sigmas and the grade's bias sigmas, an empty pose history."""
    x0 = np.zeros(L.size)
    x0[L.p] = X_WB0.translation()
    x0[L.v] = np.asarray(v_W0, float)
    x0[L.q] = X_WB0.rotation().ToQuaternion().wxyz()
    tilt, yaw = math.radians(c.initial_tilt_sigma_deg), math.radians(c.initial_yaw_sigma_deg)
    P0 = np.diag(
        np.concatenate(
            [
                [c.initial_position_sigma_m**2] * 2 + [0.05**2],
                [c.initial_velocity_sigma_mps**2] * 3,
                [tilt**2, tilt**2, yaw**2],
                [max(spec.accel_bias_sigma, 1e-4) ** 2] * 3,
                [max(spec.gyro_bias_sigma, 1e-6) ** 2] * 3,
            ]
        )
    )
    x0[L.P] = P0.ravel()
    x0[L.hist] = np.tile(np.concatenate([[-1.0], x0[L.p], x0[L.q]]), _HIST)
    x0[L.last_scan] = x0[L.last_gnss] = x0[L.last_imu] = -1.0
    x0[L.last_nhc] = -np.inf
    return x0
