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


def _skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def se3_exp_many(omega: np.ndarray, v: np.ndarray, dt: np.ndarray):
    """Rotations (N, 3, 3) and translations (N, 3) of Exp((omega, v) * dt) for each dt."""
    dt = np.asarray(dt, float)
    w = float(np.linalg.norm(omega))
    theta = w * dt
    n = len(dt)
    if w < 1e-9:
        return np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), np.outer(dt, v)
    K = _skew(omega / w)
    K2 = K @ K
    s, c = np.sin(theta), np.cos(theta)
    R = np.eye(3)[None] + s[:, None, None] * K[None] + (1 - c)[:, None, None] * K2[None]
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(theta > 1e-9, (1 - c) / theta, 0.5 * theta)
        b = np.where(theta > 1e-9, (theta - s) / theta, theta ** 2 / 6)
    V = np.eye(3)[None] + a[:, None, None] * K[None] + b[:, None, None] * K2[None]
    trans = np.einsum("nij,j->ni", V, v) * dt[:, None]
    return R, trans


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
    # A lidar fires its lasers in groups (a VLP-16 column: 16 points at one time), so the
    # motion is computed once per distinct firing time.
    times, group = np.unique(scan.time, return_inverse=True)
    R, t = se3_exp_many(omega_S, v_S, scan.period_s - times.astype(float))   # X_{S_i S_e}, t_e - t_i >= 0
    group = group.ravel()
    p = scan.xyz.astype(float) - t[group]
    p_e = np.einsum("nji,nj->ni", R[group], p)                 # R^T (p_i - t)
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
