"""Build stage: the ROS 2 bag (``lbdrake run --bag``). A BagRecorder wired to the rover's
sensors, the pole camera, ground truth, the EKF, perception's obstacle channels and the
controller, one topic each (README, "ROS 2 bags"):

  /lidar/<name>/points      sensor_msgs/PointCloud2   <name> (Velodyne XYZIRT, stamp = scan start)
  /imu/data                 sensor_msgs/Imu           imu
  /gnss/fix                 sensor_msgs/NavSatFix     gnss (STATUS_NO_FIX without a fix)
  /<camera>/image_raw       sensor_msgs/Image         <camera>_optical (rgb8)
  /<camera>/camera_info     sensor_msgs/CameraInfo    <camera>_optical
  /ground_truth/odom        nav_msgs/Odometry         map -> base_link (the plant's state)
  /localization/odom        nav_msgs/Odometry         map -> base_link (the EKF's estimate)
  /tf, /tf_static           tf2_msgs/TFMessage        map -> odom -> base_link -> each sensor frame
  /perception/obstacles, /v2i/tracks, /planning/conflict_zones, /controller/mode
                            visualization_msgs/MarkerArray

Frames: ``map`` is the world; ``odom`` coincides with it (a simulation has no odometry drift
to correct: map -> odom is a static identity); odom -> base_link is the rover's true pose (the
frames the sensors really were in); sensor frames are static on base_link, the pole camera's
on map. The EKF's estimate is its own Odometry topic, not a TF frame."""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from lbdrake.control.collision_aware_controller import ControllerStatus, Mode
from lbdrake.estimation.stages import imu_white_sigma
from lbdrake.io import ros_messages as rm
from lbdrake.io.bag_recorder import BagConfig, BagRecorder, abstract
from lbdrake.messages import LidarScan, ObstacleList

MAP, ODOM, BASE_LINK, IMU_FRAME, GNSS_FRAME = "map", "odom", "base_link", "imu", "gnss"
# Marker colours per obstacle channel topic (others: grey).
CHANNEL_COLOURS = {"/perception/obstacles": (1.0, 0.5, 0.0, 0.6), "/v2i/tracks": (0.1, 0.8, 1.0, 0.6)}
PRIOR_MAP_FILE = "prior_map.pcd"


@dc.dataclass(frozen=True)
class LidarSource:
    name: str  # its frame id
    scan: object  # LidarScan port
    period_s: float  # the lidar's revolution
    offset_s: float  # its second slice's time in a revolution: a scan published at the first is there
    X_BS: RigidTransform


@dc.dataclass(frozen=True)
class CameraSource:
    name: str  # topics /<name>/..., frame <name>_optical
    image: object  # ImageRgba8U port
    rate_hz: float  # its reader's rate (the images it sees)
    intrinsics: tuple  # (width, height, fx, fy, cx, cy)
    parent: str  # MAP (a fixed camera) or BASE_LINK
    X_PC: RigidTransform  # optical frame in the parent
    baseline_tx: float = 0.0  # CameraInfo P[3] of a stereo pair's right camera


@dc.dataclass
class BagSources:
    """What the recorder reads, filled by the builder from earlier stages."""

    truth_state: object  # the rover's plant state [x, y, yaw, vx, vy, wz]
    controller_status: object
    controller_rate_hz: float
    lidars: list = dc.field(default_factory=list)
    imu: object | None = None  # the Imu block and its config
    imu_config: object | None = None
    gnss: object | None = None  # the Gnss block and its rate
    gnss_rate_hz: float = 0.0
    ekf: object | None = None
    cameras: list = dc.field(default_factory=list)
    obstacle_channels: dict = dc.field(default_factory=dict)  # topic -> ObstacleList port
    approaches: list = dc.field(default_factory=list)
    prior_map: object | None = None


def add_bag_recorder(builder, config: BagConfig, src: BagSources) -> BagRecorder:
    """Adds the recorder, wired to every source there is; the prior map (when localization
    runs) is written beside the bag's .mcap as ``prior_map.pcd`` when the bag closes."""
    rec = builder.AddSystem(BagRecorder(config))
    static = [rm.transform_stamped(0.0, MAP, ODOM, RigidTransform())]
    for lidar in src.lidars:
        _record_lidar(builder, rec, lidar)
        static.append(rm.transform_stamped(0.0, BASE_LINK, lidar.name, lidar.X_BS))
    static += _record_imu_gnss(builder, rec, src)
    for cam in src.cameras if config.images else ():
        _record_camera(builder, rec, cam)
        static.append(rm.transform_stamped(0.0, cam.parent, f"{cam.name}_optical", cam.X_PC))
    rec.add_static("/tf_static", "tf2_msgs/msg/TFMessage", [(0.0, rm.tf_message(static))])
    _record_odometry(builder, rec, src)
    _record_markers(builder, rec, src)
    if src.prior_map is not None:
        rec.after_close(lambda path: write_prior_map_pcd(src.prior_map, path / PRIOR_MAP_FILE))
    return rec


def write_prior_map_pcd(prior_map, path: Path) -> Path:
    """The prior map (world frame, with normals) as a binary PCD, by Open3D."""
    from lbdrake.lazy_import import o3d

    if not o3d.io.write_point_cloud(str(path), prior_map.cloud(), write_ascii=False):
        raise OSError(f"Open3D could not write {path}")
    return path


def _stream(
    builder, rec: BagRecorder, topic: str, msgtype: str, sources: dict, period_s: float, offset_s: float, stamp, convert
) -> None:
    """rec.add_stream with ``sources`` {port name: (source port, model)} connected."""
    rec.add_stream(topic, msgtype, {n: m for n, (_, m) in sources.items()}, period_s, offset_s, stamp, convert)
    for name, (port, _) in sources.items():
        if not builder.IsConnectedOrExported(rec.GetInputPort(name)):
            builder.Connect(port, rec.GetInputPort(name))


def _record_lidar(builder, rec: BagRecorder, lidar: LidarSource) -> None:
    # Checked once a revolution, at the lidar's own second slice times: a new scan appears at
    # the first slice of the next revolution, so it is recorded a slice later. An initial
    # (never cast) scan has no slice times.
    _stream(
        builder,
        rec,
        f"/lidar/{lidar.name}/points",
        "sensor_msgs/msg/PointCloud2",
        {f"{lidar.name}_scan": (lidar.scan, abstract(LidarScan.empty(lidar.name)))},
        lidar.period_s,
        lidar.offset_s,
        lambda v, t: v[0].stamp if len(v[0].slice_times) else None,
        lambda v, stamp: rm.scan_to_pointcloud2(v[0], lidar.name),
    )


def _record_imu_gnss(builder, rec: BagRecorder, src: BagSources) -> list:
    """The IMU and GNSS topics; returns their static frames."""
    static = []
    if src.imu is not None:
        sigma = imu_white_sigma(src.imu_config)
        _stream(
            builder,
            rec,
            "/imu/data",
            "sensor_msgs/msg/Imu",
            {"imu": (src.imu.GetOutputPort("measurement"), 7)},
            src.imu.period_s,
            0.0,
            lambda v, t: v[0][6] if v[0][6] >= 0 else None,  # stamp -1: no sample yet
            lambda v, stamp: rm.imu_msg(v[0], IMU_FRAME, sigma),
        )
        static.append(rm.transform_stamped(0.0, BASE_LINK, IMU_FRAME, src.imu_config.mount.transform()))
    if src.gnss is not None:
        origin = rec.config.origin
        _stream(
            builder,
            rec,
            "/gnss/fix",
            "sensor_msgs/msg/NavSatFix",
            {"gnss": (src.gnss.GetOutputPort("fix"), 7)},
            1.0 / src.gnss_rate_hz,
            0.0,
            lambda v, t: v[0][6] if v[0][6] >= 0 else None,
            lambda v, stamp: rm.navsatfix_msg(v[0], GNSS_FRAME, origin),
        )
        # The receiver's antenna is at the body origin (Gnss).
        static.append(rm.transform_stamped(0.0, BASE_LINK, GNSS_FRAME, RigidTransform()))
    return static


def _record_camera(builder, rec: BagRecorder, cam: CameraSource) -> None:
    """Image and CameraInfo at the rate of the camera's reader, stamped with the capture time."""
    from pydrake.systems.sensors import ImageRgba8U

    w, h, fx, fy, cx, cy = cam.intrinsics
    frame = f"{cam.name}_optical"
    src = {f"{cam.name}_image": (cam.image, abstract(ImageRgba8U(int(w), int(h))))}
    _stream(
        builder,
        rec,
        f"/{cam.name}/image_raw",
        "sensor_msgs/msg/Image",
        src,
        1.0 / cam.rate_hz,
        0.0,
        lambda v, t: t,
        lambda v, stamp: rm.image_msg(v[0].data, stamp, frame),
    )
    _stream(
        builder,
        rec,
        f"/{cam.name}/camera_info",
        "sensor_msgs/msg/CameraInfo",
        {},
        1.0 / cam.rate_hz,
        0.0,
        lambda v, t: t,
        lambda v, stamp: rm.camera_info_msg(stamp, frame, w, h, fx, fy, cx, cy, cam.baseline_tx),
    )


def _truth(state) -> tuple[RigidTransform, np.ndarray, np.ndarray]:
    return rm.planar_pose(state), np.array([state[3], state[4], 0.0]), np.array([0.0, 0.0, state[5]])


def _record_odometry(builder, rec: BagRecorder, src: BagSources) -> None:
    """Ground truth (Odometry and odom -> base_link on /tf) and the EKF's estimate, at the
    controller's rate."""
    period = 1.0 / src.controller_rate_hz
    truth = {"truth_state": (src.truth_state, 6)}
    _stream(
        builder,
        rec,
        "/ground_truth/odom",
        "nav_msgs/msg/Odometry",
        truth,
        period,
        0.0,
        lambda v, t: t,
        lambda v, stamp: rm.odometry_msg(stamp, MAP, BASE_LINK, *_truth(v[0])),
    )
    _stream(
        builder,
        rec,
        "/tf",
        "tf2_msgs/msg/TFMessage",
        truth,
        period,
        0.0,
        lambda v, t: t,
        lambda v, stamp: rm.tf_message([rm.transform_stamped(stamp, ODOM, BASE_LINK, _truth(v[0])[0])]),
    )
    if src.ekf is not None:
        ekf = {
            "ekf_state": (src.ekf.GetOutputPort("state"), 16),
            "ekf_covariance": (src.ekf.GetOutputPort("covariance"), 225),
            "ekf_ego_state": (src.ekf.GetOutputPort("ego_state"), 6),
        }
        _stream(
            builder,
            rec,
            "/localization/odom",
            "nav_msgs/msg/Odometry",
            ekf,
            period,
            0.0,
            lambda v, t: t,
            lambda v, stamp: _ekf_odometry(stamp, *v),
        )


def _ekf_odometry(stamp: float, state, covariance, ego_state):
    """The EKF's nominal state [p, v, q (wxyz), biases] and error-state covariance (15 x 15:
    dp, dv, dtheta, biases) as Odometry: pose covariance over [dp, dtheta], twist covariance
    of the velocity turned into the body frame (the angular rate's is not estimated: zero)."""
    q = np.asarray(state[6:10], float)
    X_WB = RigidTransform(Quaternion(q / np.linalg.norm(q)), np.asarray(state[0:3], float))
    P = np.asarray(covariance, float).reshape(15, 15)
    k = [0, 1, 2, 6, 7, 8]
    R = X_WB.rotation().matrix()
    twist = np.zeros((6, 6))
    twist[:3, :3] = R.T @ P[3:6, 3:6] @ R
    return rm.odometry_msg(
        stamp,
        MAP,
        BASE_LINK,
        X_WB,
        state[3:6],
        [0.0, 0.0, ego_state[5]],
        pose_covariance=P[np.ix_(k, k)],
        twist_covariance=twist,
    )


def _record_markers(builder, rec: BagRecorder, src: BagSources) -> None:
    period = 1.0 / src.controller_rate_hz
    for topic, port in src.obstacle_channels.items():
        colour = rm.rgba(*CHANNEL_COLOURS.get(topic, (0.6, 0.6, 0.6, 0.6)))
        name = topic.strip("/").replace("/", "_")
        _stream(
            builder,
            rec,
            topic,
            "visualization_msgs/msg/MarkerArray",
            {name: (port, abstract(ObstacleList()))},
            period,
            0.0,
            lambda v, t: t,
            lambda v, stamp, ns=name, c=colour: rm.obstacle_markers(v[0], stamp, MAP, ns, c),
        )
    _stream(
        builder,
        rec,
        "/controller/mode",
        "visualization_msgs/msg/MarkerArray",
        {"controller_status": (src.controller_status, len(ControllerStatus.get_fields()))},
        period,
        0.0,
        lambda v, t: t,
        lambda v, stamp: _mode_marker(stamp, ControllerStatus(v[0])),
    )
    rec.add_static(
        "/planning/conflict_zones",
        "visualization_msgs/msg/MarkerArray",
        [(0.0, rm.conflict_zone_markers(src.approaches, 0.0, MAP))],
    )


def _mode_marker(stamp: float, status):
    mode = Mode(int(round(status.mode)))
    detail = f"threat {int(status.threat_id)}, free {status.free_distance_m:.2f} m" if status.threat_id >= 0 else ""
    return rm.mode_marker(stamp, BASE_LINK, mode.name, int(mode), detail)


# ---------------------------------------------------------------------------------------------
# Sources from the blocks that make them


def lidar_source(lidar) -> LidarSource:
    """A ``Lidar`` block's raw scans (as the sensor makes them; fault gates act downstream)."""
    offsets = lidar.slice_offsets_s  # with one slice, the next is the next revolution's first
    return LidarSource(
        lidar.get_name(), lidar.GetOutputPort("scan"), lidar.pattern.period_s, offsets[1 % len(offsets)], lidar.X_BS
    )


def pole_camera_source(camera, cfg) -> CameraSource:
    """The pole camera (a ``PoleCamera`` and its PoleCameraConfig), fixed in the world."""
    from lbdrake.sensors.infrastructure_camera import camera_pose, intrinsics

    return CameraSource(
        camera.get_name(),
        camera.color_image_output_port(),
        cfg.rate_hz,
        (cfg.width, cfg.height, *intrinsics(cfg)),
        MAP,
        camera_pose(cfg),
    )


def stereo_sources(left, right, cfg) -> list[CameraSource]:
    """The stereo rig's two RgbdSensors (``<name>_left``, ``<name>_right``) on the rover, at
    the StereoDepth rate; the right one's P carries the baseline (-fx B)."""
    k = (cfg.width, cfg.height, cfg.fx, cfg.fy, cfg.cx, cfg.cy)
    return [
        CameraSource(left.get_name(), left.color_image_output_port(), cfg.rate_hz, k, BASE_LINK, cfg.X_BC_left()),
        CameraSource(
            right.get_name(),
            right.color_image_output_port(),
            cfg.rate_hz,
            k,
            BASE_LINK,
            cfg.X_BC_right(),
            baseline_tx=-cfg.fx * cfg.baseline_m,
        ),
    ]
