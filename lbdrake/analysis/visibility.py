"""What a sensor can observe of an agent, in closed form and vectorised over time.

* Sight lines: the static scene as vertical boxes (``Occluders``, from the world's collision
  geometry); a segment from a sensor to a point is blocked when its ground track crosses a box's
  footprint (slab test) at heights within the box's height span. A segment that only touches a
  corner (the blind corner's vertex) is clear: that is the sight line's limit.
* A lidar (``LidarRule``) observes an agent when, over the agent's visible columns (vertical
  lines on its footprint's outline) inside the horizontal field of view, at least ``min_rings``
  beams of its table fall within a column's visible elevation span above the ground cut, within
  range: the oracle's rule (perception/oracle.py ``_rings_on``). For a level lidar at height h a
  beam of elevation e meets a column at horizontal distance d at z = h + d tan(e).
* A camera (``CameraRule``) observes it when a visible point of it lies in its frustum and
  depth (or distance) range.
* ``ring_distance_intervals``: the same ring rule in closed form for an agent face-on at distance
  d (near face at d, top face reaching d + depth): per beam, the distances at which it lands on
  the agent; ``distances_with_rings`` where at least n of them do.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from lbdrake.analysis.model_boxes import Box

_EPS = 1e-9


@dc.dataclass(frozen=True)
class Occluders:
    """Static boxes that hide what is behind them (walls, parked cars, poles)."""

    names: tuple[str, ...]
    centre: np.ndarray  # (M, 2)
    half: np.ndarray  # (M, 2)
    cos: np.ndarray  # (M,) of each box's yaw
    sin: np.ndarray
    z_lo: np.ndarray  # (M,)
    z_hi: np.ndarray

    @staticmethod
    def of(boxes: list[Box], min_top_m: float = 0.01) -> Occluders:
        """The boxes that stand above the ground (``min_top_m``); ground tiles hide nothing."""
        kept = [b for b in boxes if b.z_range[1] > min_top_m]
        yaw = np.array([b.yaw for b in kept], float)
        return Occluders(
            names=tuple(b.name for b in kept),
            centre=np.array([b.centre[:2] for b in kept], float).reshape(-1, 2),
            half=np.array([b.half[:2] for b in kept], float).reshape(-1, 2),
            cos=np.cos(yaw),
            sin=np.sin(yaw),
            z_lo=np.array([b.z_range[0] for b in kept], float),
            z_hi=np.array([b.z_range[1] for b in kept], float),
        )

    def __len__(self) -> int:
        return len(self.names)

    def _in_box_frames(self, v: np.ndarray) -> np.ndarray:
        """Planar vectors (..., M, 2) rotated by minus each box's yaw."""
        return np.stack([self.cos * v[..., 0] + self.sin * v[..., 1], -self.sin * v[..., 0] + self.cos * v[..., 1]], -1)

    def clear(self, p_WO: np.ndarray, p_WP: np.ndarray) -> np.ndarray:
        """Per segment from O to P (broadcast (..., 3) arrays): no box blocks it."""
        p_WO, p_WP = np.broadcast_arrays(np.asarray(p_WO, float), np.asarray(p_WP, float))
        if len(self) == 0:
            return np.ones(p_WP.shape[:-1], bool)
        o, d = p_WO[..., None, :], (p_WP - p_WO)[..., None, :]
        o_l, d_l = self._in_box_frames(o[..., :2] - self.centre), self._in_box_frames(d[..., :2])
        parallel = np.abs(d_l) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-self.half - o_l) / d_l
            t2 = (self.half - o_l) / d_l
        inside = np.abs(o_l) < self.half
        t_lo = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        t_hi = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        t_in = np.maximum(t_lo.max(axis=-1), 0.0)
        t_out = np.minimum(t_hi.min(axis=-1), 1.0)
        crosses = t_out - t_in > _EPS
        z_in, z_out = o[..., 2] + t_in * d[..., 2], o[..., 2] + t_out * d[..., 2]
        low, high = np.minimum(z_in, z_out), np.maximum(z_in, z_out)
        blocked = crosses & (high > self.z_lo + _EPS) & (low < self.z_hi - _EPS)
        return ~blocked.any(axis=-1)


@dc.dataclass(frozen=True)
class View:
    """Per time: some point of the agent in sight (static scene only), inside the field of view
    (frustum or horizontal sector), within range; observed by the channel's rule; lidar rings."""

    in_sight: np.ndarray
    in_fov: np.ndarray
    in_range: np.ndarray
    observed: np.ndarray
    rings: np.ndarray | None = None


def in_sector(azimuth: np.ndarray, centre_rad: float, width_rad: float) -> np.ndarray:
    """Inside the horizontal sector of ``width_rad`` centred on ``centre_rad`` (edges included)."""
    if width_rad >= 2 * math.pi - _EPS:
        return np.ones(np.shape(azimuth), bool)
    off = (azimuth - centre_rad + math.pi) % (2 * math.pi) - math.pi
    return np.abs(off) <= width_rad / 2 + _EPS


@dc.dataclass(frozen=True)
class LidarRule:
    elevations_rad: np.ndarray  # the beam table, sorted
    min_range_m: float
    max_range_m: float
    horizontal_fov_rad: float
    fov_center_rad: float
    ground_cut_m: float  # the detector's ground removal: returns below it do not count
    min_rings: int

    def view(self, p_S: np.ndarray, visible: np.ndarray) -> View:
        """``p_S`` (N, K, L, 3): points of K columns at L heights (from the ground cut to the
        top) in the sensor frame; ``visible`` (N, K, L): in sight."""
        horiz = np.hypot(p_S[..., 0], p_S[..., 1])
        el = np.arctan2(p_S[..., 2], horiz)
        lo = np.where(visible, el, np.inf).min(axis=-1)[..., None]
        hi = np.where(visible, el, -np.inf).max(axis=-1)[..., None]
        seen = visible.any(axis=-1)
        centre = p_S.mean(axis=-2)
        in_fov = seen & in_sector(
            np.arctan2(centre[..., 1], centre[..., 0]), self.fov_center_rad, self.horizontal_fov_rad
        )
        e = self.elevations_rad
        slant = np.hypot(centre[..., 0], centre[..., 1])[..., None] / np.cos(e)
        ranged = in_fov[..., None] & (slant >= self.min_range_m) & (slant <= self.max_range_m)
        hits = ranged & (e >= lo - _EPS) & (e <= hi + _EPS)
        rings = hits.any(axis=1).sum(axis=-1)
        return View(
            in_sight=seen.any(axis=1),
            in_fov=in_fov.any(axis=1),
            in_range=ranged.any(axis=(1, 2)),
            observed=rings >= self.min_rings,
            rings=rings,
        )


@dc.dataclass(frozen=True)
class CameraRule:
    """A pinhole camera in its frame C (x right, y down, z forward)."""

    tan_half_h: float
    tan_half_v: float
    min_range_m: float
    max_range_m: float
    range_is_depth: bool  # stereo: depth z; the pole camera: distance

    def view(self, p_C: np.ndarray, visible: np.ndarray) -> View:
        """``p_C`` (N, K, L, 3): points of the agent in the camera frame; ``visible``: in sight."""
        z = p_C[..., 2]
        zs = np.where(z > _EPS, z, np.inf)
        frustum = (
            (z > _EPS)
            & (np.abs(p_C[..., 0] / zs) <= self.tan_half_h + _EPS)
            & (np.abs(p_C[..., 1] / zs) <= self.tan_half_v + _EPS)
        )
        r = z if self.range_is_depth else np.linalg.norm(p_C, axis=-1)
        ranged = (r >= self.min_range_m) & (r <= self.max_range_m)
        seen_fov = visible & frustum
        axes = (1, 2)
        return View(
            in_sight=visible.any(axis=axes),
            in_fov=seen_fov.any(axis=axes),
            in_range=(seen_fov & ranged).any(axis=axes),
            observed=(seen_fov & ranged).any(axis=axes),
        )


# ------------------------------------------------------------------------------------------------
# The ring rule in closed form (level lidar, agent face-on)


def ring_distance_intervals(
    elevations_rad, mount_height_m: float, low_m: float, top_m: float, depth_m: float = 0.0
) -> np.ndarray:
    """(B, 2): per beam, the horizontal distances d of the agent's near face at which the beam
    lands on the agent between ``low_m`` (the ground cut, or the agent's bottom if higher) and
    ``top_m``: on the near face where low <= h + d tan(e) <= top, or, looking down on it, on its
    top face, which reaches ``depth_m`` behind the near face. Empty intervals are (inf, -inf)."""
    t = np.tan(np.asarray(elevations_rad, float))
    h = float(mount_height_m)
    out = np.empty((len(t), 2))
    for k, tk in enumerate(t):
        if abs(tk) < 1e-15:
            out[k] = (0.0, np.inf) if low_m <= h <= top_m else (np.inf, -np.inf)
            continue
        a, b = sorted(((low_m - h) / tk, (top_m - h) / tk))  # near-face hits: z in [low, top]
        a = max(a, 0.0)
        if tk < 0.0 and h > top_m:
            a = max(a - depth_m, 0.0)  # lands on the top face behind
        out[k] = (a, b) if a <= b else (np.inf, -np.inf)
    return out


def ring_count(intervals: np.ndarray, d) -> np.ndarray:
    """Rings on the agent with its near face at distance(s) d."""
    d = np.asarray(d, float)[..., None]
    return np.sum((d >= intervals[:, 0] - _EPS) & (d <= intervals[:, 1] + _EPS), axis=-1)


def distances_with_rings(intervals: np.ndarray, min_rings: int) -> list[tuple[float, float]]:
    """The distance intervals over which at least ``min_rings`` beams land on the agent."""
    ok = intervals[:, 0] <= intervals[:, 1]
    events = sorted([(a, 0) for a in intervals[ok, 0]] + [(b, 1) for b in intervals[ok, 1]])
    out, count, start = [], 0, None
    for d, kind in events:  # at equal d an opening comes before a closing
        count += 1 if kind == 0 else -1
        if kind == 0 and count == min_rings:
            start = d
        elif kind == 1 and count == min_rings - 1 and start is not None:
            out.append((float(start), float(d)))
            start = None
    return out


def lane_sight_reach(
    occluders: Occluders, p_WS, lane_x: float, side: float, height_m: float, y_max: float, step_m: float = 0.01
) -> float:
    """How far from the rover's path (|y|, on ``side`` = +1 or -1) the points (lane_x, y,
    height_m) of a lane stay in sight of a sensor at p_WS, from the path outwards: refined by
    bisection to 1e-9 m. ``y_max`` if all of it is in sight."""
    p_WS = np.asarray(p_WS, float)

    def clear(y):
        y = np.atleast_1d(y)
        pts = np.stack([np.full_like(y, lane_x), side * y, np.full_like(y, height_m)], axis=-1)
        return occluders.clear(p_WS, pts)

    ys = np.arange(0.0, y_max + step_m, step_m)
    ok = clear(ys)
    if ok.all():
        return float(y_max)
    k = int(np.argmin(ok))
    if k == 0:
        return 0.0
    lo, hi = ys[k - 1], ys[k]
    while hi - lo > 1e-10:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if clear(mid)[0] else (lo, mid)
    return float(lo)
