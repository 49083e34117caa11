"""Multi-object tracking on the ground plane: constant-velocity Kalman filters with gated
nearest-neighbour association. Tracks keep their identity through short detection gaps.

A track's velocity is trusted (``velocity_trusted``) only once it has been confirmed and the
velocity it had predicted the next ``velocity_checks`` detections (their innovations within the
``consistency_chi2`` gate, one after another). A detection that lies on a static surface (its
``surface_dir``: the surface's direction on the ground, a wall seen at a grazing angle) measures
only where it is across that surface: how far along it the visible part reaches depends on the
sensor's viewpoint and sampling, not on any motion (the aperture problem), so such an update
leaves the position along the surface alone and forgets the velocity along it; its velocity
across the surface (an object crossing a wall's line) is kept and checked as usual."""

import dataclasses as dc
import math

import numpy as np

from lbdrake.errors import ScenarioError

# Prior velocity variance of a new track ((m/s)^2): unknown, a few m/s either way.
_UNKNOWN_VELOCITY_VAR = 4.0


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
    # Its velocity is trusted once, besides, this many consecutive detections after the first two
    # (which give the velocity) fell within consistency_chi2 of its prediction (2 dof, 99 %).
    velocity_checks: int = 0
    consistency_chi2: float = 9.21
    # On a static surface, the speed across it that shows real motion, in its own sigmas.
    surface_moving_sigmas: float = 2.0
    # A confirmed track is deleted after this long without a detection.
    max_coast_s: float = 1.0
    # A tentative one (fewer than confirm_hits detections) after this long: its velocity is
    # unknown, so its gate widens fast, and one kept for as long as a confirmed track is caught
    # by whatever detection comes within it, then confirmed with a velocity from two unrelated
    # detections (a merged blob's and, a second later, the rover's own: a ghost moving at 1 m/s).
    tentative_coast_s: float = 0.15

    def validate(self, prefix: str) -> None:
        if self.confirm_hits < 1 or self.velocity_checks < 0:
            raise ScenarioError(f"field '{prefix}': confirm_hits must be >= 1 and velocity_checks >= 0")
        for name in ("measurement_sigma_m", "gate_chi2", "gate_m", "tentative_coast_s"):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0, got {getattr(self, name)!r}")
        if not self.tentative_coast_s <= self.max_coast_s:
            raise ScenarioError(
                f"field '{prefix}.tentative_coast_s': a tentative track coasts at most as long as a confirmed one "
                f"(max_coast_s {self.max_coast_s}), got {self.tentative_coast_s}"
            )

    @property
    def detections_to_trust(self) -> int:
        """Detections after the first before a track's velocity is trusted: what its pipeline's
        latency counts in sensor periods."""
        return self.confirm_hits - 1 + self.velocity_checks


@dc.dataclass(frozen=True)
class Track:
    id: int
    stamp: float  # time of the state
    x: np.ndarray  # [px, py, vx, vy]
    P: np.ndarray  # 4 x 4 covariance
    hits: int
    last_update: float
    half_extents: tuple
    yaw: float
    consistent: int = 0  # consecutive detections that agreed with the predicted velocity
    surface_dir: tuple | None = None  # the static surface the newest detection lay on
    # Bottom and top of the newest detection (world z; unknown: 0, inf), so that a sensor seeing
    # past where the track was can tell it has gone.
    z_range: tuple = (0.0, math.inf)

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


def velocity_trusted(track: Track, config: TrackerConfig) -> bool:
    """Confirmed, and its velocity checked against ``velocity_checks`` detections in a row; on a
    static surface, besides, moving across it by more than ``surface_moving_sigmas`` of its own
    uncertainty (a part of a wall cannot; an object crossing the wall's line does)."""
    if track.hits < config.confirm_hits or track.consistent < config.velocity_checks:
        return False
    if track.surface_dir is None:
        return True
    n = np.array([-track.surface_dir[1], track.surface_dir[0]]) / math.hypot(*track.surface_dir)
    across, var = float(n @ track.x[2:]), float(n @ track.P[2:, 2:] @ n)
    return abs(across) > config.surface_moving_sigmas * math.sqrt(var)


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


def _measurement_model(detection):
    """(H, projection) of a detection: the full ground position, or, on a static surface, only
    the component across it (projection: the 1 x 2 normal)."""
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 1] = 1.0
    u = getattr(detection, "surface_dir", None)
    if u is None:
        return H, np.eye(2)
    n = np.array([[-u[1], u[0]]]) / math.hypot(*u)
    return n @ H, n


def _update(tr: Track, x, P, d, t: float, config: TrackerConfig) -> Track:
    """Kalman update of a predicted track with its detection, and the consistency count."""
    H, proj = _measurement_model(d)
    Rm = proj @ proj.T * config.measurement_sigma_m**2
    S = H @ P @ H.T + Rm
    r = proj @ np.asarray(d.p_W, float) - H @ x
    nis = float(r @ np.linalg.solve(S, r))
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ r
    I_KH = np.eye(4) - K @ H
    P = I_KH @ P @ I_KH.T + K @ Rm @ K.T  # Joseph form
    on_surface = proj.shape[0] == 1
    if on_surface:
        # Forget the velocity along the surface: the visible part slides, nothing moves along it.
        u = np.array(d.surface_dir, float) / math.hypot(*d.surface_dir)
        Tv = np.eye(4)
        Tv[2:, 2:] = np.outer(proj[0], proj[0])
        x, P = Tv @ x, Tv @ P @ Tv.T
        P[2:, 2:] += _UNKNOWN_VELOCITY_VAR * np.outer(u, u)
    # The velocity is tested from the third detection on (two gave it): did it predict this one?
    consistent = (tr.consistent + 1 if nis <= config.consistency_chi2 else 0) if tr.hits >= 2 else 0
    return Track(
        tr.id,
        t,
        x,
        P,
        tr.hits + 1,
        t,
        tuple(d.half_extents),
        d.yaw,
        consistent,
        tuple(d.surface_dir) if on_surface else None,
        _z_range(d),
    )


def _z_range(d) -> tuple:
    """A detection's (bottom, top) when it has them (lidar clusters: z_min, height_m)."""
    if hasattr(d, "z_min") and hasattr(d, "height_m"):
        return (float(d.z_min), float(d.height_m))
    return (0.0, math.inf)


def step(state: TrackerState, detections, t: float, config: TrackerConfig) -> TrackerState:
    """Predicts every track to t, associates ``detections`` (each with .p_W, .half_extents, .yaw
    and optionally .surface_dir) greedily by Mahalanobis distance within the gates, updates,
    starts and ends tracks."""
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 1] = 1.0
    Rm = np.eye(2) * config.measurement_sigma_m**2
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
        out.append(_update(tr, x, P, detections[j], t, config))
    for i, (tr, x, P) in enumerate(predicted):
        coast = config.max_coast_s if tr.hits >= config.confirm_hits else config.tentative_coast_s
        if i not in used_t and t - tr.last_update <= coast:
            out.append(dc.replace(tr, stamp=t, x=x, P=P))
    next_id = state.next_id
    for j, d in enumerate(detections):
        if j in used_d:
            continue
        P0 = np.diag([config.measurement_sigma_m**2] * 2 + [_UNKNOWN_VELOCITY_VAR] * 2)
        surface = getattr(d, "surface_dir", None)
        out.append(
            Track(
                next_id,
                t,
                np.array([*d.p_W, 0.0, 0.0]),
                P0,
                1,
                t,
                tuple(d.half_extents),
                d.yaw,
                surface_dir=tuple(surface) if surface is not None else None,
                z_range=_z_range(d),
            )
        )
        next_id += 1
    return TrackerState(tuple(sorted(out, key=lambda tr: tr.id)), next_id)
