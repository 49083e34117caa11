"""Accuracy of a pose estimate against ground truth: per-axis error statistics of seed 000 table 2
(ME, MAE, MSE, SD) and seed 002 table 4 (mean, STD, RMSE), the heading error in degrees, and
TUM trajectory files (``t x y z qx qy qz qw``) that ``evo_ape tum truth.tum estimate.tum`` reads.
The statistics evo also computes (RMSE of the position error, horizontally and in 3-D) are
checked against evo's APE in tests/evaluation/test_evo_agreement.py; evo is GPL-3.0, so it is
a test dependency, not imported by lbdrake (BSD-3-Clause). Used by the run's outcome and by
``lbdrake eval-localization``."""

from __future__ import annotations

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
from pydrake.math import RollPitchYaw

AXES = ("east", "north", "up")


@dc.dataclass
class AxisStats:
    ME: float
    MAE: float
    MSE: float
    SD: float
    RMSE: float
    max_abs: float

    @staticmethod
    def of(e: np.ndarray) -> AxisStats:
        if len(e) == 0:
            return AxisStats(*(math.nan,) * 6)
        return AxisStats(
            float(e.mean()),
            float(np.abs(e).mean()),
            float((e**2).mean()),
            float(e.std()),
            float(np.sqrt((e**2).mean())),
            float(np.abs(e).max()),
        )


@dc.dataclass
class LocalizationStats:
    label: str
    samples: int
    axes: dict  # axis -> AxisStats
    horizontal_rmse_m: float
    heading: AxisStats  # degrees

    def to_json(self) -> dict:
        return {
            "label": self.label,
            "samples": self.samples,
            "horizontal_rmse_m": self.horizontal_rmse_m,
            "axes": {k: dc.asdict(v) for k, v in self.axes.items()},
            "heading_deg": dc.asdict(self.heading),
        }


def errors(series: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, estimate, truth, error) with error[:, :3] position (m) and error[:, 3] heading (deg)."""
    te, est = series["ekf_pose"]
    tt, truth = series["truth_pose"]
    n = min(len(te), len(tt))
    est, truth, t = est[:, :n], truth[:, :n], te[:n]
    e = np.zeros((n, 4))
    e[:, :3] = (est[:3] - truth[:3]).T
    e[:, 3] = np.degrees((est[5] - truth[5] + math.pi) % (2 * math.pi) - math.pi)
    return t, est, truth, e


def stats(label: str, e: np.ndarray, mask: np.ndarray | None = None) -> LocalizationStats:
    if mask is not None:
        e = e[mask]
    return LocalizationStats(
        label,
        len(e),
        {a: AxisStats.of(e[:, i]) for i, a in enumerate(AXES)},
        float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))) if len(e) else math.nan,
        AxisStats.of(e[:, 3]),
    )


def write_tum(path: Path, t: np.ndarray, pose: np.ndarray) -> None:
    """pose: (6, N) [x, y, z, roll, pitch, yaw]. Truth and estimate are written with the same
    stamps t (the loggers share one rate), so evo's nearest-time association pairs row k with row
    k as ``errors`` does, as long as the stamps stay strictly increasing at 1 us."""
    stamps = np.round(np.asarray(t, dtype=float), 6)
    if len(stamps) > 1 and not np.all(np.diff(stamps) > 0):
        raise ValueError(f"{path}: TUM stamps must increase strictly at 1 us resolution")
    rows = []
    for k in range(len(t)):
        q = RollPitchYaw(pose[3:6, k]).ToQuaternion()
        rows.append(
            f"{t[k]:.6f} {pose[0, k]:.6f} {pose[1, k]:.6f} {pose[2, k]:.6f} "
            f"{q.x():.9f} {q.y():.9f} {q.z():.9f} {q.w():.9f}"
        )
    path.write_text("\n".join(rows) + "\n")
