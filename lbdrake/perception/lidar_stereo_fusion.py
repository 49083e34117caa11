"""Lidar-stereo fusion, geometric (seed 000 fuses sparse lidar depth into the stereo cost volume;
we do it on the results): lidar points are projected into the left image; stereo depths that
disagree with a lidar depth in the same image neighbourhood by more than ``gate_sigma`` times the
stereo depth error (Z^2 sigma_d / f B, at least ``min_gate_m``) are rejected as outliers; where
stereo found nothing the lidar point stands alone (it fills the hole). The output is one point
set in the lidar frame, the stereo points' ring set to 1000 + their row band so a detector can
still count distinct rows, which ``ObstacleDetector`` takes like a scan.
"""

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from scipy import ndimage

from lbdrake.messages import STEREO_RING_OFFSET, LidarScan
from lbdrake.sensors.stereo_camera import StereoCameraConfig


@dc.dataclass
class FusionConfig:
    gate_sigma: float = 4.0
    min_gate_m: float = 0.15
    # Image grid (px) on which lidar depths vet the stereo points of the 3 x 3 cells around them.
    window_px: int = 8
    # Stereo points captured more than this many stereo frame periods away from the scan are not
    # fused (a frozen or silent camera: old points, placed where the rover was then, would be
    # obstacles in the wrong place); the scan then stands alone.
    max_age_periods: float = 3.0


def fuse(
    lidar: LidarScan, stereo: LidarScan, X_SC: RigidTransform, cam: StereoCameraConfig, config: FusionConfig
) -> tuple[LidarScan, np.ndarray]:
    """Returns (fused point set in the lidar frame S, mask of the stereo points kept)."""
    keep = np.ones(len(stereo), bool)
    if abs(lidar.stamp - stereo.stamp) > config.max_age_periods / cam.rate_hz:
        keep[:] = False  # too old (or from the future of a replayed scan)
    if keep.any() and len(lidar):
        # Lidar points in the camera frame, projected.
        X_CS = X_SC.inverse()
        pl = lidar.xyz.astype(float) @ X_CS.rotation().matrix().T + X_CS.translation()
        front = pl[:, 2] > cam.min_depth_m
        pl = pl[front]
        ul = cam.fx * pl[:, 0] / pl[:, 2] + cam.cx
        vl = cam.fy * pl[:, 1] / pl[:, 2] + cam.cy
        inside = (ul >= 0) & (ul < cam.width) & (vl >= 0) & (vl < cam.height)
        ul, vl, zl = ul[inside], vl[inside], pl[inside, 2]
        ps = stereo.xyz.astype(float)
        us = cam.fx * ps[:, 0] / ps[:, 2] + cam.cx
        vs = cam.fy * ps[:, 1] / ps[:, 2] + cam.cy
        zs = ps[:, 2]
        if len(zl):
            # Lidar depths binned on an image grid of window_px cells: per cell the nearest and
            # farthest return. A stereo point is vetted by the 3 x 3 cells around it, and kept if
            # it lies within the gate of that depth span (edges see two surfaces). The spans of
            # every 3 x 3 neighbourhood are taken on the grid at once (it has ~5,000 cells, a
            # frame ~20,000 stereo points); the grid has two empty cells around the image, where
            # a stereo point just outside it, or far outside it (clipped), finds no lidar depth.
            w = config.window_px
            nu, nv = -(-cam.width // w) + 4, -(-cam.height // w) + 4
            cell = (np.floor(ul / w).astype(np.intp) + 2) * nv + np.floor(vl / w).astype(np.intp) + 2
            zmin, zmax = np.full(nu * nv, np.inf), np.full(nu * nv, -np.inf)
            np.minimum.at(zmin, cell, zl)
            np.maximum.at(zmax, cell, zl)
            # Each cell's 3 x 3 neighbourhood (the border cells' neighbours inside the grid).
            lo_grid = ndimage.minimum_filter(zmin.reshape(nu, nv), size=3, mode="constant", cval=np.inf)
            hi_grid = ndimage.maximum_filter(zmax.reshape(nu, nv), size=3, mode="constant", cval=-np.inf)
            # (A point that is not finite finds no lidar depth either, as one far outside.)
            iu = np.clip(np.nan_to_num(np.floor(us / w), nan=-2.0), -2, nu - 3).astype(np.intp) + 2
            iv = np.clip(np.nan_to_num(np.floor(vs / w), nan=-2.0), -2, nv - 3).astype(np.intp) + 2
            lo, hi = lo_grid[iu, iv], hi_grid[iu, iv]
            vetted = np.isfinite(lo)
            sigma = zs**2 * cam.disparity_sigma_px / (cam.fx * cam.baseline_m)
            gate = np.maximum(config.gate_sigma * sigma, config.min_gate_m)
            keep = ~vetted | ((zs >= lo - gate) & (zs <= hi + gate))
    ps_S = stereo.xyz[keep].astype(float) @ X_SC.rotation().matrix().T + X_SC.translation()
    fused = LidarScan(
        sensor=f"{lidar.sensor}+{stereo.sensor}",
        stamp=lidar.stamp,
        xyz=np.concatenate([lidar.xyz, ps_S.astype(np.float32)]),
        intensity=np.concatenate([lidar.intensity, stereo.intensity[keep]]),
        ring=np.concatenate([lidar.ring.astype(np.uint16), (stereo.ring[keep] + STEREO_RING_OFFSET).astype(np.uint16)]),
        time=np.concatenate([lidar.time, np.full(int(keep.sum()), lidar.period_s, np.float32)]),
        range=np.concatenate([lidar.range, np.linalg.norm(ps_S, axis=1).astype(np.float32)]),
        slice_times=lidar.slice_times,
        slice_poses=lidar.slice_poses,
        period_s=lidar.period_s,
    )
    return fused, keep


class LidarStereoFusion(LeafSystem):
    """Inputs ``lidar_scan`` (deskewed, lidar frame S) and ``stereo_points`` (left camera frame C).
    Output ``points``: the fused set in S. X_SC is the camera's pose in the lidar frame."""

    def __init__(
        self, config: FusionConfig, camera: StereoCameraConfig, X_SC: RigidTransform, name: str = "lidar_stereo_fusion"
    ):
        super().__init__()
        self.set_name(name)
        self._config, self._camera, self._X_SC = config, camera, X_SC
        self._lidar = self.DeclareAbstractInputPort("lidar_scan", AbstractValue.Make(LidarScan.empty()))
        self._stereo = self.DeclareAbstractInputPort("stereo_points", AbstractValue.Make(LidarScan.empty()))
        self.DeclareAbstractOutputPort("points", lambda: AbstractValue.Make(LidarScan.empty()), self._calc)

    def _calc(self, context, output):
        fused, _ = fuse(self._lidar.Eval(context), self._stereo.Eval(context), self._X_SC, self._camera, self._config)
        output.set_value(fused)
