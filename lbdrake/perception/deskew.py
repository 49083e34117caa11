"""Ego-motion compensation of a spinning-lidar scan (deskew).

Seed 001 eq. 4.2-4.3 rotate and translate each point by the yaw rate and planar velocity over
its time offset. Here the same idea in SE(3): with the sensor's twist xi = (omega_S, v_S)
constant over the scan, the sensor pose at a point's firing time t_i seen from the scan-end pose
is X_{S_e S_i} = Exp(-xi (t_e - t_i)), and every point is moved to p_e = X_{S_e S_i} p_i.
The twist comes from the ``ego_state`` input — the estimate, not ground truth, once the EKF
exists — and the mount X_BS.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lbdrake.messages import LidarScan


def moved_back(p: np.ndarray, omega: np.ndarray, v: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """R_i^T (p_i - t_i) for X_i = (R_i, t_i) = Exp((omega, v) dt_i), per point: where a point
    measured at p_i in the frame at time t_i lies in the frame at t_i + dt_i, under a constant
    twist. Rodrigues on the vectors (no per-point matrices): with unit axis k and theta = |omega| dt,
    R^T x = x cos(theta) - sin(theta) k x x + (1 - cos(theta)) (k . x) k, and
    t = dt (v + a k x v + b k x (k x v)), a = (1 - cos theta) / theta, b = (theta - sin theta) / theta."""
    dt = np.asarray(dt, float)
    w = float(np.linalg.norm(omega))
    if w < 1e-9:
        return p - np.outer(dt, v)  # a pure translation
    k = np.asarray(omega, float) / w
    kv = np.cross(k, v)
    kkv = np.cross(k, kv)
    theta = w * dt
    s, c = np.sin(theta), np.cos(theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(theta > 1e-9, (1 - c) / theta, 0.5 * theta)
        b = np.where(theta > 1e-9, (theta - s) / theta, theta**2 / 6)
    x = p - np.column_stack([dt, dt * a, dt * b]) @ np.array([v, kv, kkv])  # p - t (one matmul)
    along = (1 - c) * (x @ k)
    k_x = np.empty_like(x)  # k x x, by components (np.cross is slow)
    k_x[:, 0] = k[1] * x[:, 2] - k[2] * x[:, 1]
    k_x[:, 1] = k[2] * x[:, 0] - k[0] * x[:, 2]
    k_x[:, 2] = k[0] * x[:, 1] - k[1] * x[:, 0]
    x *= c[:, None]
    x -= s[:, None] * k_x
    x += along[:, None] * k
    return x


def sensor_twist(ego_state, X_BS: RigidTransform):
    """(omega_S, v_S): angular and linear velocity of the sensor frame, expressed in S, of a
    planar vehicle with state [x, y, yaw, vx_W, vy_W, yaw_rate]."""
    _, _, yaw, vx, vy, wz = ego_state
    c, s = math.cos(yaw), math.sin(yaw)
    v_B = np.array([c * vx + s * vy, -s * vx + c * vy, 0.0])
    w_B = np.array([0.0, 0.0, wz])
    R_BS = X_BS.rotation().matrix()
    v_S = R_BS.T @ (v_B + np.cross(w_B, X_BS.translation()))
    return R_BS.T @ w_B, v_S


def deskew(scan: LidarScan, omega_S: np.ndarray, v_S: np.ndarray) -> LidarScan:
    """The scan with every point moved into the sensor frame at the scan's end."""
    if len(scan) == 0:
        return scan
    p_e = moved_back(
        scan.xyz.astype(float),
        np.asarray(omega_S, float),
        np.asarray(v_S, float),
        scan.period_s - scan.time.astype(float),
    )  # t_e - t_i >= 0
    return dc.replace(scan, xyz=p_e.astype(np.float32))


class Deskew(LeafSystem):
    """Inputs ``scan`` (raw LidarScan) and ``ego_state`` (velocity estimate); output ``scan``
    (points in the sensor frame at the scan's end)."""

    def __init__(self, X_BS: RigidTransform, name: str = "deskew"):
        super().__init__()
        self.set_name(name)
        self._X_BS = X_BS
        self._scan = self.DeclareAbstractInputPort("scan", AbstractValue.Make(LidarScan.empty()))
        self._ego = self.DeclareVectorInputPort("ego_state", 6)
        self.DeclareAbstractOutputPort("scan", lambda: AbstractValue.Make(LidarScan.empty()), self._calc)

    def _calc(self, context, output):
        omega, v = sensor_twist(self._ego.Eval(context), self._X_BS)
        output.set_value(deskew(self._scan.Eval(context), omega, v))
