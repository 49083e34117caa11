"""lbdrake's values as ROS 2 messages (rosbags' pure-Python types, ROS 2 Humble store, CDR):
LidarScan <-> sensor_msgs/PointCloud2 in the Velodyne drivers' XYZIRT layout, IMU samples,
GNSS fixes on a local tangent plane, camera images and their intrinsics, odometry, TF and
visualisation markers. No ROS install is needed; ``lbdrake/io/bag_recorder.py`` writes these
into a rosbag2 (MCAP) and a reader (``read_pointcloud2``) takes scans back out.

Conventions: stamps are simulated time (s -> builtin_interfaces/Time); the world frame is
``map``; camera frames are optical (x right, y down, z forward: Drake's camera frame C too)."""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Any

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from rosbags.typesys import Stores, get_typestore

from lbdrake.messages import LidarScan

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
# Message classes made by rosbags at run time: typed as Any (a type checker cannot see their fields).
_T: dict[str, Any] = TYPESTORE.types
PointField = _T["sensor_msgs/msg/PointField"]
Marker = _T["visualization_msgs/msg/Marker"]
NavSatStatus = _T["sensor_msgs/msg/NavSatStatus"]
NavSatFix = _T["sensor_msgs/msg/NavSatFix"]

# The fields and packed layout velodyne_pointcloud's PointcloudXYZIRT publishes (22 bytes a
# point, little endian): tools written for real VLP-16 bags read ours unchanged.
VELODYNE_FIELDS = (
    ("x", 0, PointField.FLOAT32),
    ("y", 4, PointField.FLOAT32),
    ("z", 8, PointField.FLOAT32),
    ("intensity", 12, PointField.FLOAT32),
    ("ring", 16, PointField.UINT16),
    ("time", 18, PointField.FLOAT32),
)
_XYZIRT = np.dtype(
    {
        "names": [f[0] for f in VELODYNE_FIELDS],
        "offsets": [f[1] for f in VELODYNE_FIELDS],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "itemsize": 22,
    }
)
# PointField datatype -> numpy type (sensor_msgs/PointField's constants).
_DATATYPES = {
    PointField.INT8: "i1",
    PointField.UINT8: "u1",
    PointField.INT16: "i2",
    PointField.UINT16: "u2",
    PointField.INT32: "i4",
    PointField.UINT32: "u4",
    PointField.FLOAT32: "f4",
    PointField.FLOAT64: "f8",
}


def serialize(msg) -> memoryview:
    return TYPESTORE.serialize_cdr(msg, msg.__msgtype__)


def deserialize(raw, msgtype: str):
    return TYPESTORE.deserialize_cdr(raw, msgtype)


# ---------------------------------------------------------------------------------------------
# Basics


def ros_time(t: float):
    """Simulated seconds as builtin_interfaces/Time (rounded to the nanosecond)."""
    ns = int(round(t * 1e9))
    return _T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def header(t: float, frame_id: str):
    return _T["std_msgs/msg/Header"](stamp=ros_time(t), frame_id=frame_id)


def _vector3(v):
    return _T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quaternion(R: RotationMatrix):
    q = R.ToQuaternion()
    return _T["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(), z=q.z(), w=q.w())


def pose_msg(X: RigidTransform):
    p = X.translation()
    return _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]), orientation=_quaternion(X.rotation())
    )


def transform_from_msg(tf) -> RigidTransform:
    """geometry_msgs/Transform as X_PC."""
    from pydrake.common.eigen_geometry import Quaternion

    q, p = tf.rotation, tf.translation
    return RigidTransform(Quaternion(q.w, q.x, q.y, q.z), [p.x, p.y, p.z])


def transform_stamped(t: float, parent: str, child: str, X_PC: RigidTransform):
    tf = _T["geometry_msgs/msg/Transform"](
        translation=_vector3(X_PC.translation()), rotation=_quaternion(X_PC.rotation())
    )
    return _T["geometry_msgs/msg/TransformStamped"](header=header(t, parent), child_frame_id=child, transform=tf)


def tf_message(transforms):
    return _T["tf2_msgs/msg/TFMessage"](transforms=list(transforms))


# ---------------------------------------------------------------------------------------------
# Lidar


def scan_to_pointcloud2(scan: LidarScan, frame_id: str):
    """A scan as velodyne_pointcloud publishes one: a 1 x N unordered cloud of XYZIRT points in
    the sensor frame, header.stamp the scan start, ``time`` per point in s since that stamp."""
    pts = np.zeros(len(scan), dtype=_XYZIRT)
    if len(scan):
        pts["x"], pts["y"], pts["z"] = scan.xyz[:, 0], scan.xyz[:, 1], scan.xyz[:, 2]
        pts["intensity"], pts["ring"], pts["time"] = scan.intensity, scan.ring, scan.time
    fields = [PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in VELODYNE_FIELDS]
    return _T["sensor_msgs/msg/PointCloud2"](
        header=header(scan.stamp, frame_id),
        height=1,
        width=len(scan),
        fields=fields,
        is_bigendian=False,
        point_step=_XYZIRT.itemsize,
        row_step=_XYZIRT.itemsize * len(scan),
        data=np.frombuffer(pts.tobytes(), np.uint8),
        is_dense=True,
    )


def read_pointcloud2(msg) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xyz (N, 3) float32, intensity (N,) float32, ring (N,) uint16, time (N,) float32, s since
    the stamp) of a PointCloud2 with x, y, z, intensity, ring and time fields, read by the field
    table (any offsets, datatypes and byte order), not by assuming our own layout."""
    by_name = {f.name: f for f in msg.fields}
    missing = [n for n, _, _ in VELODYNE_FIELDS if n not in by_name]
    if missing:
        raise ValueError(f"PointCloud2 has no field {', '.join(missing)} (fields: {', '.join(by_name)})")
    order = ">" if msg.is_bigendian else "<"
    names = [n for n, _, _ in VELODYNE_FIELDS]
    dtype = np.dtype(
        {
            "names": names,
            "offsets": [by_name[n].offset for n in names],
            "formats": [order + _DATATYPES[by_name[n].datatype] for n in names],
            "itemsize": msg.point_step,
        }
    )
    n = msg.width * msg.height
    rows = np.asarray(msg.data, np.uint8).reshape(msg.height, msg.row_step)[:, : msg.width * msg.point_step]
    pts = np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dtype, count=n)
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    return xyz, pts["intensity"].astype(np.float32), pts["ring"].astype(np.uint16), pts["time"].astype(np.float32)


def pointcloud2_to_scan(msg, period_s: float = 0.1) -> LidarScan:
    """The LidarScan a PointCloud2 holds (sensor = its frame id, range = |xyz|; the true slice
    poses a simulated scan carries are not in a bag)."""
    xyz, intensity, ring, time = read_pointcloud2(msg)
    return LidarScan(
        sensor=msg.header.frame_id,
        stamp=stamp_s(msg.header.stamp),
        xyz=xyz,
        intensity=intensity,
        ring=ring,
        time=time,
        range=np.linalg.norm(xyz, axis=1).astype(np.float32),
        period_s=period_s,
    )


# ---------------------------------------------------------------------------------------------
# IMU and GNSS


def imu_msg(sample, frame_id: str, white_sigma) -> object:
    """An ``Imu`` sample [f (3), w (3), stamp] as sensor_msgs/Imu: linear_acceleration is the
    specific force (+9.81 m/s^2 up at rest, as ROS IMU drivers report it); no orientation
    estimate (orientation_covariance[0] = -1, the message's convention); covariances the
    sensor's white noise per sample ``white_sigma`` [accel (3), gyro (3)]."""
    s = np.asarray(white_sigma, float)
    no_orientation = np.zeros(9)
    no_orientation[0] = -1.0
    return _T["sensor_msgs/msg/Imu"](
        header=header(float(sample[6]), frame_id),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=no_orientation,
        angular_velocity=_vector3(sample[3:6]),
        angular_velocity_covariance=np.diag(s[3:6] ** 2).ravel(),
        linear_acceleration=_vector3(sample[0:3]),
        linear_acceleration_covariance=np.diag(s[0:3] ** 2).ravel(),
    )


# WGS 84
_A = 6378137.0
_F = 1.0 / 298.257223563
_E2 = _F * (2.0 - _F)


@dc.dataclass(frozen=True)
class LocalOrigin:
    """Where lbdrake's local world sits on the Earth: its origin at (lat, lon, alt) on WGS 84,
    world x east, y north, z up (an ENU tangent plane there). The default is an arbitrary,
    documented point (the Technical University of Munich's main campus); nothing in a run
    depends on it, only the NavSatFix numbers do."""

    lat_deg: float = 48.14966
    lon_deg: float = 11.56786
    alt_m: float = 520.0

    def _ecef0_and_R(self) -> tuple[np.ndarray, np.ndarray]:
        lat, lon = math.radians(self.lat_deg), math.radians(self.lon_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        n = _A / math.sqrt(1.0 - _E2 * sl * sl)
        ecef0 = np.array([(n + self.alt_m) * cl * co, (n + self.alt_m) * cl * so, (n * (1 - _E2) + self.alt_m) * sl])
        # Columns: east, north, up in ECEF.
        R = np.array([[-so, -sl * co, cl * co], [co, -sl * so, cl * so], [0.0, cl, sl]])
        return ecef0, R

    def to_geodetic(self, p_enu) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of a world point (ECEF, then Bowring's iteration)."""
        ecef0, R = self._ecef0_and_R()
        x, y, z = ecef0 + R @ np.asarray(p_enu, float)
        lon = math.atan2(y, x)
        r = math.hypot(x, y)
        lat = math.atan2(z, r * (1.0 - _E2))
        for _ in range(5):  # converges to < 1e-12 rad in 3
            n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
            alt = r / math.cos(lat) - n
            lat = math.atan2(z, r * (1.0 - _E2 * n / (n + alt)))
        n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
        return math.degrees(lat), math.degrees(lon), r / math.cos(lat) - n

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """The world point of a geodetic position (the inverse of ``to_geodetic``)."""
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        n = _A / math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
        ecef = np.array(
            [
                (n + alt_m) * math.cos(lat) * math.cos(lon),
                (n + alt_m) * math.cos(lat) * math.sin(lon),
                (n * (1 - _E2) + alt_m) * math.sin(lat),
            ]
        )
        ecef0, R = self._ecef0_and_R()
        return R.T @ (ecef - ecef0)


def navsatfix_msg(fix, frame_id: str, origin: LocalOrigin):
    """A ``Gnss`` fix [x, y, z, valid, sigma_h, sigma_v, stamp] as sensor_msgs/NavSatFix. Without
    a fix: STATUS_NO_FIX, NaN position, covariance unknown (the held vector's position is not a
    measurement then)."""
    stamp, valid = float(fix[6]), fix[3] > 0.5
    status = NavSatStatus(
        status=NavSatStatus.STATUS_FIX if valid else NavSatStatus.STATUS_NO_FIX, service=NavSatStatus.SERVICE_GPS
    )
    lat, lon, alt = origin.to_geodetic(fix[0:3]) if valid else (math.nan, math.nan, math.nan)
    cov = np.diag([fix[4] ** 2, fix[4] ** 2, fix[5] ** 2]).ravel() if valid else np.zeros(9)
    return NavSatFix(
        header=header(stamp, frame_id),
        status=status,
        latitude=lat,
        longitude=lon,
        altitude=alt,
        position_covariance=cov,
        position_covariance_type=(
            NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN if valid else NavSatFix.COVARIANCE_TYPE_UNKNOWN
        ),
    )


# ---------------------------------------------------------------------------------------------
# Cameras


def image_msg(rgba: np.ndarray, t: float, frame_id: str):
    """A Drake RGBA image (H x W x 4 uint8) as an ``rgb8`` sensor_msgs/Image (alpha dropped)."""
    rgb = np.ascontiguousarray(np.asarray(rgba)[:, :, :3], np.uint8)
    h, w = rgb.shape[:2]
    return _T["sensor_msgs/msg/Image"](
        header=header(t, frame_id), height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w, data=rgb.reshape(-1)
    )


def camera_info_msg(
    t: float,
    frame_id: str,
    width: int,
    height: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    baseline_tx: float = 0.0,
):
    """A distortion-free pinhole's sensor_msgs/CameraInfo. ``baseline_tx``: for the right camera
    of a rectified stereo pair, -fx * baseline (P[3], the message's convention)."""
    K = np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
    P = np.array([fx, 0.0, cx, baseline_tx, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    roi = _T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _T["sensor_msgs/msg/CameraInfo"](
        header=header(t, frame_id),
        height=int(height),
        width=int(width),
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=K,
        r=np.eye(3).ravel(),
        p=P,
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


# ---------------------------------------------------------------------------------------------
# Odometry


def odometry_msg(
    t: float,
    frame_id: str,
    child_frame_id: str,
    X_WB: RigidTransform,
    v_W,
    w_W,
    pose_covariance=None,
    twist_covariance=None,
):
    """nav_msgs/Odometry: the pose in ``frame_id``, the twist in the child (body) frame, as the
    message defines them; covariances (6 x 6, [x y z rx ry rz]) zero when not given."""
    R_BW = X_WB.rotation().inverse()
    twist = _T["geometry_msgs/msg/Twist"](
        linear=_vector3(R_BW @ np.asarray(v_W, float)), angular=_vector3(R_BW @ np.asarray(w_W, float))
    )
    pc = np.zeros(36) if pose_covariance is None else np.asarray(pose_covariance, float).ravel()
    tc = np.zeros(36) if twist_covariance is None else np.asarray(twist_covariance, float).ravel()
    return _T["nav_msgs/msg/Odometry"](
        header=header(t, frame_id),
        child_frame_id=child_frame_id,
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=pose_msg(X_WB), covariance=pc),
        twist=_T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=tc),
    )


def planar_pose(state) -> RigidTransform:
    """X_WB of a planar state [x, y, yaw, ...] (the plant's rover state, the EKF's ego_state)."""
    return RigidTransform(RotationMatrix.MakeZRotation(float(state[2])), [float(state[0]), float(state[1]), 0.0])


# ---------------------------------------------------------------------------------------------
# Markers


def rgba(r: float, g: float, b: float, a: float = 1.0):
    return _T["std_msgs/msg/ColorRGBA"](r=float(r), g=float(g), b=float(b), a=float(a))


def marker(
    t: float,
    frame_id: str,
    ns: str,
    id: int,
    type: int,
    X: RigidTransform = RigidTransform(),
    scale=(1.0, 1.0, 1.0),
    colour=None,
    text: str = "",
    action: int = Marker.ADD,
    frame_locked: bool = False,
):
    """One visualization_msgs/Marker (lifetime 0: until replaced or deleted)."""
    return Marker(
        header=header(t, frame_id),
        ns=ns,
        id=int(id),
        type=int(type),
        action=int(action),
        pose=pose_msg(X),
        scale=_vector3(scale),
        color=colour or rgba(1, 1, 1),
        lifetime=_T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
        frame_locked=frame_locked,
        points=[],
        colors=[],
        texture_resource="",
        texture=_T["sensor_msgs/msg/CompressedImage"](
            header=header(t, frame_id), format="", data=np.zeros(0, np.uint8)
        ),
        uv_coordinates=[],
        text=text,
        mesh_resource="",
        mesh_file=_T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )


# Height of a box whose top is unknown (an obstacle list's z_range is open upwards).
_UNKNOWN_TOP_M = 1.0


def obstacle_markers(obstacles, t: float, frame_id: str, ns: str, colour):
    """An ObstacleList as a MarkerArray: a DELETEALL (the previous list's boxes go), then one
    box per obstacle (its footprint, its z range) and an arrow along its velocity when known."""
    out = [marker(t, frame_id, ns, 0, Marker.CUBE, action=Marker.DELETEALL)]
    for k, ob in enumerate(obstacles):
        z0, z1 = ob.z_range
        z1 = z0 + _UNKNOWN_TOP_M if not math.isfinite(z1) else z1
        X = RigidTransform(RotationMatrix.MakeZRotation(ob.yaw), [ob.p_W[0], ob.p_W[1], 0.5 * (z0 + z1)])
        out.append(
            marker(
                t,
                frame_id,
                ns,
                2 * k,
                Marker.CUBE,
                X,
                (2 * ob.half_extents[0], 2 * ob.half_extents[1], max(z1 - z0, 0.01)),
                colour,
                text=ob.name or ob.source,
            )
        )
        speed = math.hypot(*ob.v_W)
        if ob.velocity_known and speed > 1e-3:
            Xa = RigidTransform(
                RotationMatrix.MakeZRotation(math.atan2(ob.v_W[1], ob.v_W[0])), [ob.p_W[0], ob.p_W[1], z1 + 0.05]
            )
            out.append(marker(t, frame_id, ns, 2 * k + 1, Marker.ARROW, Xa, (speed, 0.05, 0.05), colour))
    return _T["visualization_msgs/msg/MarkerArray"](markers=out)


def conflict_zone_markers(approaches, t: float, frame_id: str):
    """Each hidden approach's conflict zone (where its lane meets the rover's path), drawn as
    Meshcat draws it: a 0.6 x 0.9 m amber patch on the floor."""
    out = [
        marker(
            t,
            frame_id,
            "conflict_zone",
            k,
            Marker.CUBE,
            RigidTransform([float(a.lane[0][0]), float(a.lane[0][1]), 0.012]),
            (0.6, 0.9, 0.01),
            rgba(1.0, 0.85, 0.0, 0.35),
            text=a.name,
        )
        for k, a in enumerate(approaches)
    ]
    return _T["visualization_msgs/msg/MarkerArray"](markers=out)


_MODE_COLOURS = (rgba(0.1, 0.8, 0.2), rgba(1.0, 0.8, 0.0), rgba(0.9, 0.1, 0.1))  # cruise, slow, stop


def mode_marker(t: float, frame_id: str, mode_name: str, mode: int, detail: str = ""):
    """The controller's mode as a text over the rover (in its body frame), coloured as the
    Meshcat lamp is."""
    text = mode_name + (f" ({detail})" if detail else "")
    m = marker(
        t,
        frame_id,
        "controller_mode",
        0,
        Marker.TEXT_VIEW_FACING,
        RigidTransform([0.0, 0.0, 1.2]),
        (0.2, 0.2, 0.2),
        _MODE_COLOURS[min(max(int(mode), 0), 2)],
        text=text,
        frame_locked=True,
    )
    return _T["visualization_msgs/msg/MarkerArray"](markers=[m])
