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
        # Plain floats for the scalar projection (called at control rates: numpy's per-call
        # overhead on a handful of segments would cost 10x the arithmetic).
        self._segments = [
            (float(a[0]), float(a[1]), float(u[0]), float(u[1]), float(length), float(s0))
            for a, u, length, s0 in zip(p[:-1], self._dir, seg_len, self.s_points[:-1])
        ]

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
        px, py = float(p[0]), float(p[1])
        last = len(self._segments) - 1
        best = (math.inf, 0.0, 0.0)
        for k, (ax, ay, ux, uy, length, s0) in enumerate(self._segments):
            rx, ry = px - ax, py - ay
            t = rx * ux + ry * uy
            if k > 0 and t < 0.0:
                t = 0.0
            if k < last and t > length:
                t = length
            dx, dy = px - (ax + ux * t), py - (ay + uy * t)  # rounding as a + u t: decides vertex ties
            d2 = dx * dx + dy * dy
            if d2 < best[0]:
                best = (d2, s0 + t, ux * ry - uy * rx)
        return best[1], best[2]

    def crossing(self, other: Path, extend_other: bool = True) -> tuple[float, float] | None:
        """Where ``other`` first crosses this path: (s on this path, s on other), or None. This
        path is taken as drawn; ``other`` also along the extensions of its end segments (an agent
        may start before its first point, a lane may end short of the road)."""
        best = None
        for a, d, la, sa in zip(self.points[:-1], self._dir, self._seg_len, self.s_points[:-1]):
            for j, (b, e, lb, sb) in enumerate(zip(other.points[:-1], other._dir, other._seg_len, other.s_points[:-1])):
                den = d[0] * e[1] - d[1] * e[0]
                if abs(den) < 1e-12:
                    continue  # parallel segments never cross
                r = b - a
                t = (r[0] * e[1] - r[1] * e[0]) / den  # along this segment
                u = (r[0] * d[1] - r[1] * d[0]) / den  # along the other's
                lo = -math.inf if (extend_other and j == 0) else 0.0
                hi = math.inf if (extend_other and j == len(other._seg) - 1) else lb
                if -1e-9 <= t <= la + 1e-9 and lo - 1e-9 <= u <= hi + 1e-9:
                    hit = (float(sa + t), float(sb + u))
                    if best is None or hit[0] < best[0]:
                        best = hit
        return best


def pure_pursuit_steer(x: float, y: float, yaw: float, path: Path, lookahead_m: float, wheelbase_m: float) -> float:
    """Steering angle that drives the rear axle toward the path point one lookahead ahead."""
    s, _ = path.project((x, y))
    target = path.point_at(s + lookahead_m)
    dx, dy = target[0] - x, target[1] - y
    alpha = math.atan2(dy, dx) - yaw
    ld = max(math.hypot(dx, dy), 1e-6)
    return math.atan2(2.0 * wheelbase_m * math.sin(alpha), ld)
