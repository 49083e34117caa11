"""Reads a recording (a ROS 2 bag, MCAP or SQLite storage; a ROS 1 ``.bag``) with the pure-Python
``rosbags`` library into lbdrake's own values, all of it before anything runs, so that a bad bag
is one line naming the file and the topic or field:

* ``sensor_msgs/msg/PointCloud2`` -> ``LidarScan`` (sensor frame; x, y, z required; intensity,
  ring and the per-point ``time`` of the Velodyne driver layout when present — float32 seconds
  since the header stamp; Ouster's uint32 ``t`` in ns and Hesai's absolute float64 ``timestamp``
  are read too);
* ``sensor_msgs/msg/Imu`` -> the IMU sample [f (3), w (3), stamp] the EKF reads;
* ``sensor_msgs/msg/NavSatFix`` -> the GNSS fix [x, y, z, valid, sigma_h, sigma_v, stamp] in the
  map frame: latitude, longitude and altitude in the local east-north-up frame of an origin
  (``LocalOrigin``: the one given, else the bag's own, which lbdrake's exporter writes into
  metadata.yaml, else lbdrake's default);
* ``nav_msgs/msg/Odometry`` (ground truth) -> [x, y, z, roll, pitch, yaw] and the world-frame
  velocity (the twist is in the child frame, as ROS has it);
* ``/tf_static`` -> the lidar's mount: the transform whose child is the clouds' frame.

Stamps are the headers', on the recording's clock, relative to its origin ``t0_ns`` (the
earliest header stamp read).
"""

from __future__ import annotations

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from lbdrake.errors import ScenarioError
from lbdrake.io.bag_recorder import ORIGIN_KEY
from lbdrake.io.ros_messages import LocalOrigin, transform_from_msg
from lbdrake.messages import LidarScan

POINTCLOUD2, IMU, NAVSATFIX, ODOMETRY = (
    "sensor_msgs/msg/PointCloud2",
    "sensor_msgs/msg/Imu",
    "sensor_msgs/msg/NavSatFix",
    "nav_msgs/msg/Odometry",
)
# PointField datatypes -> numpy
_POINT_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
TF_STATIC, TF_MESSAGE = "/tf_static", "tf2_msgs/msg/TFMessage"
NO_FIX = (0.0, 0.0, 0.0, 0.0, 1.0, 1.0, -1.0)


@dc.dataclass
class Recording:
    """What a bag holds for localization, stamps in seconds since ``t0_ns``."""

    path: Path
    topics: dict  # "lidar", "imu", "gnss", "truth" -> topic name (or None)
    t0_ns: int
    scans: list  # LidarScan, stamp = scan start
    scan_period_s: float
    point_time: bool  # every scan has per-point times (deskew possible)
    imu: np.ndarray  # (N, 7) [f (3), w (3), stamp]
    gnss: np.ndarray  # (M, 7) [x, y, z, valid, sigma_h, sigma_v, stamp]
    truth_t: np.ndarray  # (K,)
    truth_pose: np.ndarray  # (6, K) [x, y, z, roll, pitch, yaw]
    truth_v_W: np.ndarray  # (3, K)
    lidar_mount: RigidTransform | None = None  # X_PS from /tf_static (P: base_link), when there
    origin: LocalOrigin = dc.field(default_factory=LocalOrigin)

    @property
    def imu_period_s(self) -> float:
        return float(np.median(np.diff(self.imu[:, 6])))

    @property
    def end_s(self) -> float:
        """The last stamp of any stream (a scan counts at its end)."""
        ends = [self.imu[-1, 6], self.scans[-1].stamp + self.scan_period_s]
        ends += [self.gnss[-1, 6]] if len(self.gnss) else []
        ends += [self.truth_t[-1]] if len(self.truth_t) else []
        return float(max(ends))


@dc.dataclass
class Topics:
    """Topic names asked for; None: the only topic of its type (truth: none unless asked)."""

    lidar: str | None = None
    imu: str | None = None
    gnss: str | None = None
    truth: str | None = None


# Per-point times beyond this from the stamp (s) are not a revolution's (a lidar spins at >= 1 Hz).
MAX_POINT_TIME_SPAN_S = 1.0


def _check_layout(path, topic: str, msg, used) -> None:
    """The fields fit in a point, the points in a row, the rows in the data: one line otherwise."""
    for f in used:
        if int(f.offset) + np.dtype(_POINT_TYPES[f.datatype]).itemsize > int(msg.point_step):
            raise ScenarioError(
                f"{path}: topic '{topic}': PointCloud2 field '{f.name}' at offset {f.offset} does not fit its "
                f"point_step {msg.point_step}"
            )
    if int(msg.height) > 1 and int(msg.row_step) < int(msg.width) * int(msg.point_step):
        raise ScenarioError(
            f"{path}: topic '{topic}': PointCloud2 row_step {msg.row_step} is shorter than width x point_step "
            f"({msg.width} x {msg.point_step})"
        )
    if len(msg.data) < int(msg.height) * int(msg.row_step):
        raise ScenarioError(
            f"{path}: topic '{topic}': PointCloud2 holds {len(msg.data)} bytes, height x row_step needs "
            f"{int(msg.height) * int(msg.row_step)}"
        )


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _pick(reader, kind: str, msgtype: str, asked: str | None, flag: str, path: Path, required: bool):
    """The topic of ``msgtype`` to read: the one asked for, else the only one of that type."""
    topics = {name: info.msgtype for name, info in reader.topics.items()}
    if asked is not None:
        if asked not in topics:
            raise ScenarioError(
                f"{path}: topic '{asked}' ({flag}) is not in the bag; its topics: "
                f"{', '.join(f'{n} ({t})' for n, t in sorted(topics.items())) or 'none'}"
            )
        if topics[asked] != msgtype:
            raise ScenarioError(f"{path}: topic '{asked}' ({flag}) is {topics[asked]}, expected {msgtype}")
        return asked
    found = sorted(n for n, t in topics.items() if t == msgtype)
    if len(found) > 1:
        raise ScenarioError(
            f"{path}: {len(found)} {msgtype} topics ({', '.join(found)}): choose the {kind} with {flag}"
        )
    if not found and required:
        raise ScenarioError(
            f"{path}: no {msgtype} topic ({kind}) in the bag; its topics: "
            f"{', '.join(f'{n} ({t})' for n, t in sorted(topics.items())) or 'none'}"
        )
    return found[0] if found else None


def cloud_to_scan(msg, topic: str, path: Path, sensor: str = "lidar") -> tuple[int, LidarScan, bool]:
    """(header stamp ns, LidarScan with stamp 0 and period 0, whether it had per-point times)."""
    fields = {f.name: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise ScenarioError(
            f"{path}: topic '{topic}': PointCloud2 has no '{missing[0]}' field (fields: {', '.join(fields) or 'none'})"
        )
    for f in fields.values():
        if f.datatype not in _POINT_TYPES:
            raise ScenarioError(
                f"{path}: topic '{topic}': PointCloud2 field '{f.name}' has unknown datatype {f.datatype}"
            )
    end = ">" if msg.is_bigendian else "<"
    used = [f for f in fields.values() if f.name in ("x", "y", "z", "intensity", "ring", "time", "t", "timestamp")]
    _check_layout(path, topic, msg, used)
    dtype = np.dtype(
        {
            "names": [f.name for f in used],
            "formats": [end + _POINT_TYPES[f.datatype] for f in used],
            "offsets": [int(f.offset) for f in used],
            "itemsize": int(msg.point_step),
        }
    )
    n, width = int(msg.width) * int(msg.height), int(msg.width)
    raw = np.asarray(msg.data, dtype=np.uint8)
    if msg.height > 1 and msg.row_step != width * msg.point_step:
        raw = raw.reshape(int(msg.height), int(msg.row_step))[:, : width * int(msg.point_step)].ravel()
    if raw.size < n * msg.point_step:
        raise ScenarioError(
            f"{path}: topic '{topic}': PointCloud2 holds {raw.size} bytes, its {n} points need {n * msg.point_step}"
        )
    pts = np.frombuffer(raw.tobytes(), dtype=dtype, count=n)
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    stamp = _stamp_ns(msg)
    has_time = True
    if "time" in fields:
        t = pts["time"].astype(np.float64)
    elif "t" in fields:
        t = pts["t"].astype(np.float64) * 1e-9
    elif "timestamp" in fields:
        t = pts["timestamp"].astype(np.float64) - stamp * 1e-9
    else:
        t, has_time = np.zeros(n), False
    ok = np.all(np.isfinite(xyz), axis=1) & np.isfinite(t) & (np.linalg.norm(xyz, axis=1) > 0)
    xyz, t = xyz[ok], t[ok]
    if has_time and len(t) and not (np.ptp(t) <= MAX_POINT_TIME_SPAN_S and np.max(np.abs(t)) <= MAX_POINT_TIME_SPAN_S):
        # Deskew reads seconds relative to the stamp, within one revolution: anything else
        # (nanoseconds, absolute times) would move every point by nonsense.
        raise ScenarioError(
            f"{path}: topic '{topic}': PointCloud2 per-point times span {np.ptp(t):.3g} s, up to {np.max(np.abs(t)):.3g} s "
            f"from the stamp: not seconds within one revolution of it"
        )
    if has_time and len(t) and t.min() < 0:  # times relative to the scan's end: the start is earlier
        stamp += int(round(t.min() * 1e9))
        t = t - t.min()
    z = np.zeros(len(xyz), np.float32)
    intensity = pts["intensity"][ok].astype(np.float32) if "intensity" in fields else z
    ring = pts["ring"][ok].astype(np.uint16) if "ring" in fields else np.zeros(len(xyz), np.uint16)
    scan = LidarScan(
        sensor=sensor,
        stamp=0.0,
        xyz=xyz,
        intensity=intensity,
        ring=ring,
        time=t.astype(np.float32),
        range=np.linalg.norm(xyz, axis=1).astype(np.float32),
        period_s=0.0,
    )
    return stamp, scan, has_time


def _imu_row(msg) -> list:
    a, w = msg.linear_acceleration, msg.angular_velocity
    return [a.x, a.y, a.z, w.x, w.y, w.z]


def _fix_row(msg, origin: LocalOrigin, default_sigma) -> list:
    p = origin.to_enu(msg.latitude, msg.longitude, msg.altitude)
    cov = np.asarray(msg.position_covariance, float)
    known = msg.position_covariance_type > 0 and cov[0] > 0 and cov[8] > 0
    sh, sv = (math.sqrt(0.5 * (cov[0] + cov[4])), math.sqrt(cov[8])) if known else default_sigma
    valid = 1.0 if msg.status.status >= 0 and all(map(math.isfinite, p)) else 0.0
    return [*(p if valid else (0.0, 0.0, 0.0)), valid, sh, sv]


def _odom_row(msg) -> list:
    p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
    R = RotationMatrix(
        Quaternion(np.array([q.w, q.x, q.y, q.z]) / max(math.sqrt(q.w**2 + q.x**2 + q.y**2 + q.z**2), 1e-12))
    )
    return [p.x, p.y, p.z, *RollPitchYaw(R).vector(), *(R.matrix() @ [v.x, v.y, v.z])]


def _check_increasing(stamps_ns: list, kind: str, topic: str, path: Path) -> None:
    d = np.diff(np.asarray(stamps_ns, dtype=np.int64))
    bad = np.flatnonzero(d <= 0)
    if len(bad):
        k = int(bad[0]) + 1
        sec = lambda ns: f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"
        raise ScenarioError(
            f"{path}: topic '{topic}' ({kind}): stamps do not increase: message {k} at "
            f"{sec(stamps_ns[k])} s, the one before at {sec(stamps_ns[k - 1])} s"
        )


def _open(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise ScenarioError(f"{path}: no such bag")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as e:  # rosbags' AnyReaderError, and its storage back ends' own
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ScenarioError(f"{path}: cannot read the bag: {reason}") from None
    return reader


def read_recording(
    path, topics: Topics = Topics(), origin: LocalOrigin | None = None, gnss_sigma=(1.0, 2.0)
) -> Recording:
    """Every message of the chosen topics, converted and checked (ScenarioError on bad input).
    ``origin``: the map frame's geodetic origin (default: the bag's; a bag with NavSatFix and no
    origin of its own needs one)."""
    path = Path(path)
    reader = _open(path)
    try:
        chosen = {
            "lidar": _pick(reader, "lidar", POINTCLOUD2, topics.lidar, "--lidar-topic", path, True),
            "imu": _pick(reader, "IMU", IMU, topics.imu, "--imu-topic", path, True),
            "gnss": _pick(reader, "GNSS", NAVSATFIX, topics.gnss, "--gnss-topic", path, False),
            "truth": (
                _pick(reader, "ground truth", ODOMETRY, topics.truth, "--truth-topic", path, True)
                if topics.truth is not None
                else None
            ),
        }
        origin = origin or _bag_origin(reader, path)
        if origin is None and chosen["gnss"] is not None:
            # Fixes become map coordinates only through the map frame's geodetic origin: a
            # guessed one would put them anywhere on Earth.
            raise ScenarioError(
                f"{path}: topic '{chosen['gnss']}': NavSatFix fixes need the map frame's geodetic origin, which "
                f"this bag does not carry (lbdrake's exporter writes it to metadata.yaml): give --origin 'lat lon alt'"
            )
        origin = origin or LocalOrigin()
        tf = TF_STATIC if reader.topics.get(TF_STATIC) and reader.topics[TF_STATIC].msgtype == TF_MESSAGE else None
        rows = _read_messages(reader, {**chosen, "tf": tf}, path, origin, gnss_sigma)
    finally:
        reader.close()
    rec = _assemble(path, chosen, rows)
    rec.origin = origin
    frame = rec.scans[0].sensor
    mounts = [
        transform_from_msg(t.transform) for msg in rows["tf"] for t in msg.transforms if t.child_frame_id == frame
    ]
    rec.lidar_mount = mounts[0] if mounts else None
    return rec


def _bag_origin(reader, path: Path) -> LocalOrigin | None:
    """The origin lbdrake's exporter wrote into the bag's metadata.yaml (custom_data; rosbags'
    Reader does not expose it, so the file is read), else None."""
    meta = path / "metadata.yaml" if path.is_dir() else None
    if meta is None or not meta.is_file():
        return None
    try:
        info = yaml.safe_load(meta.read_text()).get("rosbag2_bagfile_information", {})
    except (yaml.YAMLError, AttributeError):
        return None
    text = (info.get("custom_data") or {}).get(ORIGIN_KEY)
    if text is None:
        return None
    try:
        lat, lon, alt = (float(v) for v in str(text).split())
    except ValueError:
        raise ScenarioError(
            f"{path}: metadata custom_data '{ORIGIN_KEY}': expected 'lat lon alt', got '{text}'"
        ) from None
    return LocalOrigin(lat, lon, alt)


def _read_messages(reader, chosen: dict, path: Path, origin: LocalOrigin, gnss_sigma) -> dict:
    by_topic = {t: k for k, t in chosen.items() if t is not None}
    rows = {k: [] for k in chosen}
    conns = [c for c in reader.connections if c.topic in by_topic]
    for conn, _, raw in reader.messages(connections=conns):
        kind = by_topic[conn.topic]
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as e:
            raise ScenarioError(f"{path}: topic '{conn.topic}': cannot decode a {conn.msgtype}: {e}") from None
        if kind == "lidar":
            rows[kind].append(cloud_to_scan(msg, conn.topic, path, sensor=msg.header.frame_id))
        elif kind == "imu":
            rows[kind].append((_stamp_ns(msg), _imu_row(msg)))
        elif kind == "gnss":
            rows[kind].append((_stamp_ns(msg), _fix_row(msg, origin, gnss_sigma)))
        elif kind == "truth":
            rows[kind].append((_stamp_ns(msg), _odom_row(msg)))
        else:
            rows[kind].append(msg)
    return rows


def _assemble(path: Path, chosen: dict, rows: dict) -> Recording:
    for kind, need in (("lidar", 2), ("imu", 2)):
        if len(rows[kind]) < need:
            raise ScenarioError(
                f"{path}: topic '{chosen[kind]}' ({kind}): {len(rows[kind])} messages, at least {need} needed"
            )
    _check_increasing([r[0] for r in rows["imu"]], "IMU", chosen["imu"], path)
    _check_increasing([r[0] for r in rows["lidar"]], "lidar", chosen["lidar"], path)
    for kind in ("gnss", "truth"):
        rows[kind].sort(key=lambda r: r[0])
    t0 = min(rows[k][0][0] for k in ("lidar", "imu", "gnss", "truth") if rows.get(k))
    rel = lambda ns: (ns - t0) * 1e-9
    stamps = np.array([r[0] for r in rows["lidar"]], dtype=np.int64)
    period = float(np.median(np.diff(stamps))) * 1e-9
    if not period > 0:
        raise ScenarioError(f"{path}: topic '{chosen['lidar']}' (lidar): no scan period (stamps {stamps[:3]} ...)")
    scans = [dc.replace(s, stamp=rel(ns), period_s=period) for ns, s, _ in rows["lidar"]]
    imu = np.array([[*r, rel(ns)] for ns, r in rows["imu"]], float)
    gnss = np.array([[*r, rel(ns)] for ns, r in rows["gnss"]], float).reshape(-1, 7)
    truth = np.array([[rel(ns), *r] for ns, r in rows["truth"]], float).reshape(-1, 10)
    if not np.all(np.isfinite(imu)):
        k = int(np.flatnonzero(~np.all(np.isfinite(imu), axis=1))[0])
        raise ScenarioError(f"{path}: topic '{chosen['imu']}' (IMU): message {k} is not finite")
    return Recording(
        path,
        chosen,
        int(t0),
        scans,
        period,
        all(r[2] for r in rows["lidar"]),
        imu,
        gnss,
        truth[:, 0],
        truth[:, 1:7].T,
        truth[:, 7:10].T,
    )
