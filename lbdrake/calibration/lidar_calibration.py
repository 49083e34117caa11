"""Lidar-lidar extrinsic calibration by NDT registration (seed 001 §4.3).

Two lidars on one vehicle scan the same scenery at the same time; registering one scan onto the
other from an initial guess (e.g. tape-measured mount offsets) gives the transform between the
two sensor frames. Seed 001 uses NDT with 0.5 m voxels and a 0.01 m convergence criterion; we
run Open3D's ``registration_ndt`` with those settings, then a point-to-plane ICP pass on the
same clouds to settle the last centimetre (NDT's voxel grid limits its precision).
"""

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from lbdrake.lazy_import import o3d  # Open3D, loaded on its first use


@dc.dataclass
class CalibrationResult:
    X_TS: RigidTransform  # pose of the source lidar frame S in the target lidar frame T
    fitness: float
    inlier_rmse_m: float
    ndt_fitness: float  # fitness after the NDT stage alone

    def describe(self) -> str:
        rpy = np.degrees(RollPitchYaw(self.X_TS.rotation()).vector())
        p = self.X_TS.translation()
        return (
            f"X_TS translation [m] {p[0]:+.4f} {p[1]:+.4f} {p[2]:+.4f}  "
            f"rpy [deg] {rpy[0]:+.3f} {rpy[1]:+.3f} {rpy[2]:+.3f}  "
            f"fitness {self.fitness:.3f}  rmse {self.inlier_rmse_m:.4f} m"
        )


def _cloud(points: np.ndarray, voxel: float) -> "o3d.geometry.PointCloud":
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    if voxel > 0:
        c = c.voxel_down_sample(voxel)
    return c


def calibrate_lidar_pair(
    source_points: np.ndarray,
    target_points: np.ndarray,
    X_TS_guess: RigidTransform,
    ndt_voxel_m: float = 0.5,
    convergence_m: float = 0.01,
    max_iterations: int = 60,
    refine: bool = True,
    downsample_m: float = 0.05,
) -> CalibrationResult:
    """X_TS (source lidar frame in target lidar frame) from simultaneous scans, each in its own
    sensor frame."""
    reg = o3d.pipelines.registration
    src = _cloud(source_points, downsample_m)
    tgt = _cloud(target_points, downsample_m)
    if len(src.points) < 50 or len(tgt.points) < 50:
        raise ValueError("calibration needs at least 50 points in each scan")
    opt = reg.NormalDistributionsTransformOption()
    opt.voxel_size = ndt_voxel_m
    opt.transformation_epsilon = convergence_m
    opt.max_iteration = max_iterations
    result = reg.registration_ndt(src, tgt, opt, X_TS_guess.GetAsMatrix4())
    T = result.transformation
    ndt_fitness = float(result.fitness)
    if refine:
        tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.3, max_nn=30))
        for dist in (0.2, 0.05):
            icp = reg.registration_icp(
                src,
                tgt,
                dist,
                T,
                reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(max_iteration=50),
            )
            T = icp.transformation
        result = icp
    return CalibrationResult(
        X_TS=RigidTransform(np.asarray(T)),
        fitness=float(result.fitness),
        inlier_rmse_m=float(result.inlier_rmse),
        ndt_fitness=ndt_fitness,
    )


def load_points(path) -> np.ndarray:
    """(N, 3) points from .npz (key 'xyz', as lbdrake writes scans), .npy, or a point-cloud file
    Open3D reads (.pcd, .ply, .xyz)."""
    path = str(path)
    if path.endswith(".npz"):
        with np.load(path) as d:
            return np.asarray(d["xyz"], float)
    if path.endswith(".npy"):
        return np.asarray(np.load(path), float)
    cloud = o3d.io.read_point_cloud(path)
    if len(cloud.points) == 0:
        raise ValueError(f"no points read from '{path}'")
    return np.asarray(cloud.points)
