"""Build stage: localization. Ground truth, or IMU + deskewed lidar scans matched against the
prior map + (optionally) GNSS fused in the error-state EKF (seeds 000, 002, 003)."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.primitives import ConstantVectorSource

from lbdrake.errors import ScenarioError
from lbdrake.estimation.ekf import Ekf, EkfConfig
from lbdrake.estimation.scan_matcher import ScanMatcher, ScanMatcherConfig
from lbdrake.faults.injection import FaultInjector
from lbdrake.mapping.prior_map import PriorMap, PriorMapConfig, build_prior_map
from lbdrake.perception.deskew import Deskew
from lbdrake.sensors.gnss import Gnss, GnssConfig
from lbdrake.sensors.imu import Imu, ImuConfig, add_imu
from lbdrake.vehicle.body_pose import BodyPose
from lbdrake.vehicle.stages import World

# ground_truth: the controller reads the plant's state; ekf: IMU + lidar scan matching (+ GNSS)
# and the controller reads the estimate; ekf_passive: the EKF runs but the rover drives on
# ground truth, so that estimator variants are compared on one and the same drive.
LOCALIZATIONS = ("ground_truth", "ekf", "ekf_passive")
# What a GNSS-less EKF reads on its gnss port: never valid.
NO_FIX = [0, 0, 0, 0, 1, 1, -1.0]


@dc.dataclass
class Localization:
    imu: Imu
    gnss: Gnss | None
    deskew: Deskew
    matcher: ScanMatcher
    ekf: Ekf
    prior_map: PriorMap
    truth_pose: BodyPose


@dc.dataclass(frozen=True)
class LocalizationConfigs:
    """The configs the localization stage reads (each block's own)."""

    mode: str  # one of LOCALIZATIONS
    imu: ImuConfig
    gnss: GnssConfig
    prior_map: PriorMapConfig
    scan_matcher: ScanMatcherConfig
    ekf: EkfConfig
    wheelbase_m: float
    cg_to_front_axle_m: float


@dc.dataclass
class LocalizationWiring:
    ego_state: object  # the port the controller and perception read [x, y, yaw, vx, vy, yaw_rate]
    truth_state: object  # the plant's state of the rover
    deskew: Deskew | None  # the deskewed scan of the first lidar, when the EKF runs
    localization: Localization | None


def add_localization(
    builder, world: World, cfg: LocalizationConfigs, lidar, seed: int, scan=None, faults: FaultInjector | None = None
) -> LocalizationWiring:
    """``scan``: the lidar's scan as it reaches its readers (default the lidar's own port);
    ``faults``: the scenario's IMU, GNSS and scan-matcher faults, put where those enter."""
    truth_state = world.plant.get_state_output_port(world.ego.instance)
    if cfg.mode == "ground_truth":
        return LocalizationWiring(truth_state, truth_state, None, None)
    loc = _add_ekf_stack(
        builder,
        world,
        cfg,
        lidar,
        seed,
        scan if scan is not None else lidar.GetOutputPort("scan"),
        faults or FaultInjector(),
    )
    ego_state = loc.ekf.GetOutputPort("ego_state") if cfg.mode == "ekf" else truth_state
    return LocalizationWiring(ego_state, truth_state, loc.deskew if cfg.mode == "ekf" else None, loc)


def check_map_covers_path(prior: PriorMap, path_points) -> None:
    lo, hi = prior.bounds
    for p in path_points:
        if not prior.covers(p, margin=1.0):
            raise ScenarioError(
                f"field 'prior_map': the map ({lo[0]:.1f}..{hi[0]:.1f}, {lo[1]:.1f}.."
                f"{hi[1]:.1f} m) does not cover the rover's path point "
                f"[{p[0]:.1f}, {p[1]:.1f}]"
            )


def _add_ekf_stack(
    builder, world: World, cfg: LocalizationConfigs, lidar, seed: int, scan, faults: FaultInjector
) -> Localization:
    plant, ego = world.plant, world.ego
    body_index = int(ego.body.index())
    prior = build_prior_map(world.inspector, world.static_poses, cfg.prior_map)
    check_map_covers_path(prior, ego.path.points)
    imu = add_imu(builder, plant, cfg.imu, ego.body, seed=seed)
    gnss = None
    if cfg.gnss.enabled:
        gnss = builder.AddSystem(Gnss(cfg.gnss, body_index, seed=seed))
        builder.Connect(plant.get_body_poses_output_port(), gnss.GetInputPort("body_poses"))
    ekf = builder.AddSystem(_make_ekf(world, cfg))
    builder.Connect(
        faults.imu_sample(builder, imu.GetOutputPort("measurement"), cfg.imu, imu_white_sigma(cfg.imu)),
        ekf.GetInputPort("imu"),
    )
    if gnss is not None:
        builder.Connect(faults.gnss_fix(builder, gnss.GetOutputPort("fix")), ekf.GetInputPort("gnss"))
    else:
        no_fix = builder.AddSystem(ConstantVectorSource(NO_FIX))
        no_fix.set_name("no_gnss")
        builder.Connect(no_fix.get_output_port(), ekf.GetInputPort("gnss"))
    deskew = builder.AddSystem(Deskew(lidar.X_BS, name=f"{lidar.get_name()}_deskew"))
    builder.Connect(scan, deskew.GetInputPort("scan"))
    builder.Connect(ekf.GetOutputPort("ego_state"), deskew.GetInputPort("ego_state"))
    period = 1.0 / lidar.spec.rotation_rate_hz
    # Matched just after each revolution's last slice is in.
    matcher = builder.AddSystem(
        ScanMatcher(cfg.scan_matcher, prior, lidar.X_BS, period, offset_s=period / lidar.pattern.slices + 1e-3)
    )
    builder.Connect(deskew.GetOutputPort("scan"), matcher.GetInputPort("scan"))
    builder.Connect(ekf.GetOutputPort("pose"), matcher.GetInputPort("guess"))
    builder.Connect(faults.scan_pose(builder, matcher.GetOutputPort("measurement")), ekf.GetInputPort("scan_pose"))
    builder.Connect(matcher.GetOutputPort("covariance"), ekf.GetInputPort("scan_covariance"))
    truth = builder.AddSystem(BodyPose(body_index))
    builder.Connect(plant.get_body_poses_output_port(), truth.GetInputPort("body_poses"))
    return Localization(imu, gnss, deskew, matcher, ekf, prior, truth)


def imu_white_sigma(imu: ImuConfig) -> np.ndarray:
    """The IMU's white-noise sigma per sample [accel (3), gyro (3)], as ``Imu`` draws it."""
    spec = imu.spec
    return (
        imu.noise_scale
        * np.array([spec.accel_noise_density] * 3 + [spec.gyro_noise_density] * 3)
        * math.sqrt(imu.rate_hz)
    )


def _make_ekf(world: World, cfg: LocalizationConfigs) -> Ekf:
    """The EKF started at the rover's start pose and speed (the map-based set-up of seed 002)."""
    ego = world.ego
    x, y, yaw = ego.start_xy_yaw
    X_WB0 = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])
    v0 = [ego.start_speed * math.cos(yaw), ego.start_speed * math.sin(yaw), 0.0]
    rear_axle_B = (-(cfg.wheelbase_m - cfg.cg_to_front_axle_m), 0.0, 0.0)
    return Ekf(
        cfg.ekf,
        cfg.imu.grade,
        cfg.imu.rate_hz,
        X_WB0,
        v0,
        imu_noise_scale=cfg.imu.noise_scale,
        nonholonomic_point_B=rear_axle_B,
    )
