"""Polyline paths with arc length, and pure-pursuit steering."""

from __future__ import annotations

import math

import numpy as np


class Path:
    """A 2-D polyline parameterised by arc length s from its first point. Arc lengths before 0 and
    after the end extend the first and last segments, so a vehicle may start before the path."""

    def __init__(self, points):
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
            raise ValueError("a path needs at least two [x, y] points")
        seg = np.diff(p, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        if np.any(seg_len < 1e-9):
            raise ValueError("a path has a repeated point")
        self.points = p
        self._seg = seg
        self._seg_len = seg_len
        self._dir = seg / seg_len[:, None]
        self.s_points = np.concatenate([[0.0], np.cumsum(seg_len)])
        self.length = float(self.s_points[-1])

    def _segment(self, s: float) -> int:
        i = int(np.searchsorted(self.s_points, s, side="right")) - 1
        return min(max(i, 0), len(self._seg) - 1)

    def point_at(self, s: float) -> np.ndarray:
        i = self._segment(s)
        return self.points[i] + self._dir[i] * (s - self.s_points[i])

    def heading_at(self, s: float) -> float:
        d = self._dir[self._segment(s)]
        return math.atan2(d[1], d[0])

    def points_at(self, s: np.ndarray) -> np.ndarray:
        """point_at for an array of arc lengths: (N, 2)."""
        s = np.asarray(s, dtype=float)
        i = np.clip(np.searchsorted(self.s_points, s, side="right") - 1, 0, len(self._seg) - 1)
        return self.points[i] + self._dir[i] * (s - self.s_points[i])[:, None]

    def headings_at(self, s: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(self.s_points, np.asarray(s, float), side="right") - 1, 0, len(self._seg) - 1)
        return np.arctan2(self._dir[i, 1], self._dir[i, 0])

    def project(self, p) -> tuple[float, float]:
        """Returns (s, signed lateral offset, left positive) of the point closest to p, allowing
        the extensions beyond both ends."""
        p = np.asarray(p, dtype=float)
        rel = p - self.points[:-1]
        t = np.einsum("ij,ij->i", rel, self._dir)
        t_clip = t.copy()
        t_clip[1:] = np.maximum(t_clip[1:], 0.0)
        t_clip[:-1] = np.minimum(t_clip[:-1], self._seg_len[:-1])
        closest = self.points[:-1] + self._dir * t_clip[:, None]
        d2 = np.sum((p - closest) ** 2, axis=1)
        i = int(np.argmin(d2))
        lateral = self._dir[i, 0] * rel[i, 1] - self._dir[i, 1] * rel[i, 0]
        return float(self.s_points[i] + t_clip[i]), float(lateral)


def pure_pursuit_steer(x: float, y: float, yaw: float, path: Path, lookahead_m: float,
                       wheelbase_m: float) -> float:
    """Steering angle that drives the rear axle toward the path point one lookahead ahead."""
    s, _ = path.project((x, y))
    target = path.point_at(s + lookahead_m)
    dx, dy = target[0] - x, target[1] - y
    alpha = math.atan2(dy, dx) - yaw
    ld = max(math.hypot(dx, dy), 1e-6)
    return math.atan2(2.0 * wheelbase_m * math.sin(alpha), ld)
