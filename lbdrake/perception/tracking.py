"""Multi-object tracking on the ground plane: constant-velocity Kalman filters with gated
nearest-neighbour association. Tracks keep their identity through short detection gaps."""

import dataclasses as dc
import math

import numpy as np


@dc.dataclass
class TrackerConfig:
    # White acceleration noise of the constant-velocity model (m/s^2 per sqrt(Hz)).
    accel_noise: float = 3.0
    # Position measurement noise (1 sigma, m).
    measurement_sigma_m: float = 0.05
    # Association gate: Mahalanobis distance (chi-square, 2 dof, 99.9 %: 13.8) and metres.
    gate_chi2: float = 13.8
    gate_m: float = 1.0
    # A track is confirmed after this many associated detections.
    confirm_hits: int = 2
    # A track is deleted after this long without a detection.
    max_coast_s: float = 1.0


@dc.dataclass(frozen=True)
class Track:
    id: int
    stamp: float                 # time of the state
    x: np.ndarray                # [px, py, vx, vy]
    P: np.ndarray                # 4 x 4 covariance
    hits: int
    last_update: float
    half_extents: tuple
    yaw: float

    @property
    def position_sigma(self) -> float:
        """1-sigma position uncertainty (m), worst axis."""
        return float(np.sqrt(max(self.P[0, 0], self.P[1, 1])))

    @property
    def velocity_sigma(self) -> float:
        """1-sigma velocity uncertainty (m/s), worst axis."""
        return float(np.sqrt(max(self.P[2, 2], self.P[3, 3])))

    def __deepcopy__(self, memo):
        return self


@dc.dataclass(frozen=True)
class TrackerState:
    tracks: tuple = ()
    next_id: int = 0

    def __deepcopy__(self, memo):
        return self


def _predict(x, P, dt, q):
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    G = np.array([[0.5 * dt * dt, 0], [0, 0.5 * dt * dt], [dt, 0], [0, dt]])
    return F @ x, F @ P @ F.T + q * q * (G @ G.T)


def step(state: TrackerState, detections, t: float, config: TrackerConfig) -> TrackerState:
    """Predicts every track to t, associates ``detections`` (each with .p_W, .half_extents, .yaw)
    greedily by Mahalanobis distance within the gates, updates, starts and ends tracks."""
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 1] = 1.0
    Rm = np.eye(2) * config.measurement_sigma_m ** 2
    predicted = []
    for tr in state.tracks:
        x, P = _predict(tr.x, tr.P, t - tr.stamp, config.accel_noise)
        predicted.append((tr, x, P))
    pairs = []
    for i, (_, x, P) in enumerate(predicted):
        S = H @ P @ H.T + Rm
        Si = np.linalg.inv(S)
        for j, d in enumerate(detections):
            r = np.asarray(d.p_W) - x[:2]
            m2 = float(r @ Si @ r)
            if m2 <= config.gate_chi2 and math.hypot(*r) <= config.gate_m:
                pairs.append((m2, i, j))
    pairs.sort()
    used_t, used_d, out = set(), set(), []
    for _, i, j in pairs:
        if i in used_t or j in used_d:
            continue
        used_t.add(i)
        used_d.add(j)
        tr, x, P = predicted[i]
        d = detections[j]
        S = H @ P @ H.T + Rm
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (np.asarray(d.p_W) - x[:2])
        I_KH = np.eye(4) - K @ H
        P = I_KH @ P @ I_KH.T + K @ Rm @ K.T          # Joseph form
        out.append(Track(tr.id, t, x, P, tr.hits + 1, t, tuple(d.half_extents), d.yaw))
    for i, (tr, x, P) in enumerate(predicted):
        if i not in used_t and t - tr.last_update <= config.max_coast_s:
            out.append(Track(tr.id, t, x, P, tr.hits, tr.last_update, tr.half_extents, tr.yaw))
    next_id = state.next_id
    for j, d in enumerate(detections):
        if j in used_d:
            continue
        P0 = np.diag([config.measurement_sigma_m ** 2] * 2 + [4.0, 4.0])   # unknown velocity
        out.append(Track(next_id, t, np.array([*d.p_W, 0.0, 0.0]), P0, 1, t, tuple(d.half_extents), d.yaw))
        next_id += 1
    return TrackerState(tuple(sorted(out, key=lambda tr: tr.id)), next_id)
