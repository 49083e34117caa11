"""lbdrake localize: a recording localized offline by the same deskew, scan matcher and EKF blocks,
fed from the bag. Round trip: a simulated car-park drive, written to an MCAP bag (rosbags'
Writer; PointCloud2 in the Velodyne driver layout, Imu, NavSatFix, Odometry truth) and the map to
a .pcd, localized with ``lbdrake localize``; its horizontal RMSE within 1 cm of the EKF's in the
simulation over the same drive. Then the bad inputs, each one line naming the file and topic."""

import json

import numpy as np
import open3d as o3d
import pytest
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.cli import main
from lbdrake.errors import ScenarioError
from lbdrake.evaluation.localization import errors, stats
from lbdrake.evaluation.localize_bag import parse_pose
from lbdrake.io.bag_reader import Topics, read_recording
from lbdrake.io.ros_messages import LocalOrigin
from lbdrake.scenario import load_scenario

GARAGE = SCENARIOS / "parking_garage.yaml"
# Into the car park and down its aisle: 6 s at 2 m/s, from 2 m before the entrance (x = 0).
OVERRIDES = ["ego.start_s_m: 20.0", "simulation.duration_s: 6.0"]
EPOCH_NS = 1_700_000_000 * 10**9  # the recording's clock: the simulation's + an epoch
TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types

# The bags this file writes by hand carry no origin in their metadata: their fixes are about
# LocalOrigin()'s, given as --origin.
HAND_WRITTEN_ORIGIN = ["--origin", f"{LocalOrigin().lat_deg} {LocalOrigin().lon_deg} {LocalOrigin().alt_m}"]


def _header(t_s: float, frame: str):
    ns = EPOCH_NS + int(round(t_s * 1e9))
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame
    )


def cloud_msg(scan, t_s: float, fields=("x", "y", "z", "intensity", "ring", "time")):
    """A PointCloud2 in the Velodyne driver's layout: x, y, z, intensity float32, ring uint16,
    time float32 (s since the stamp), packed (22 bytes a point)."""
    PF = T["sensor_msgs/msg/PointField"]
    layout = {
        "x": ("<f4", 7),
        "y": ("<f4", 7),
        "z": ("<f4", 7),
        "intensity": ("<f4", 7),
        "ring": ("<u2", 4),
        "time": ("<f4", 7),
    }
    names = [f for f in layout if f in fields]
    dtype = np.dtype([(n, layout[n][0]) for n in names])
    rec = np.zeros(len(scan), dtype)
    values = {
        "x": scan.xyz[:, 0],
        "y": scan.xyz[:, 1],
        "z": scan.xyz[:, 2],
        "intensity": scan.intensity,
        "ring": scan.ring,
        "time": scan.time,
    }
    for n in names:
        rec[n] = values[n]
    pfs = [PF(name=n, offset=dtype.fields[n][1], datatype=layout[n][1], count=1) for n in names]
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(t_s, "velodyne"),
        height=1,
        width=len(scan),
        fields=pfs,
        is_bigendian=False,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * len(scan),
        data=np.frombuffer(rec.tobytes(), np.uint8),
        is_dense=True,
    )


def imu_msg(row):
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    z9 = np.zeros(9)
    return T["sensor_msgs/msg/Imu"](
        header=_header(row[6], "imu"),
        orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.r_[-1.0, np.zeros(8)],
        angular_velocity=V3(x=row[3], y=row[4], z=row[5]),
        angular_velocity_covariance=z9,
        linear_acceleration=V3(x=row[0], y=row[1], z=row[2]),
        linear_acceleration_covariance=z9,
    )


def fix_msg(row):
    lat, lon, alt = LocalOrigin().to_geodetic(row[:3])
    status = T["sensor_msgs/msg/NavSatStatus"](status=0 if row[3] > 0.5 else -1, service=1)
    cov = np.diag([row[4] ** 2, row[4] ** 2, row[5] ** 2]).ravel()
    return T["sensor_msgs/msg/NavSatFix"](
        header=_header(row[6], "gnss"),
        status=status,
        latitude=lat,
        longitude=lon,
        altitude=alt,
        position_covariance=cov,
        position_covariance_type=2,
    )


def odom_msg(t_s, pose, v_W):
    R = RollPitchYaw(pose[3:6]).ToRotationMatrix()
    q = R.ToQuaternion()
    v_B = R.matrix().T @ v_W
    P, Q, V3 = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    pose_msg = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](
            position=P(x=pose[0], y=pose[1], z=pose[2]), orientation=Q(x=q.x(), y=q.y(), z=q.z(), w=q.w())
        ),
        covariance=np.zeros(36),
    )
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=V3(x=v_B[0], y=v_B[1], z=v_B[2]), angular=V3(x=0.0, y=0.0, z=0.0)),
        covariance=np.zeros(36),
    )
    return T["nav_msgs/msg/Odometry"](
        header=_header(t_s, "map"), child_frame_id="base_link", pose=pose_msg, twist=twist
    )


def write_bag(path, streams: dict):
    """streams: topic -> (msgtype, [(receive time s, msg)])."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {topic: w.add_connection(topic, msgtype, typestore=TS) for topic, (msgtype, _) in streams.items()}
        rows = [(t, topic, msg) for topic, (_, msgs) in streams.items() for t, msg in msgs]
        for t, topic, msg in sorted(rows, key=lambda r: r[0]):
            w.write(conns[topic], EPOCH_NS + int(round(t * 1e9)), TS.serialize_cdr(msg, streams[topic][0]))


def simulate_and_record(scenario):
    """The drive in the simulation (its EKF on), and every message its sensors published."""
    built = build(scenario)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    loc = built.localization
    ports = {
        "scan": (loc.deskew.GetInputPort("scan"), loc.deskew),
        "imu": (loc.imu.GetOutputPort("measurement"), loc.imu),
        "gnss": (loc.gnss.GetOutputPort("fix"), loc.gnss),
    }
    seen = {k: {} for k in ports}

    def monitor(root):
        for k, (port, system) in ports.items():
            v = port.Eval(system.GetMyContextFromRoot(root))
            stamp = v.stamp if k == "scan" else float(v[6])
            if stamp >= 0 and (k != "scan" or len(v)) and stamp not in seen[k]:
                seen[k][stamp] = v if k == "scan" else np.array(v)
        return EventStatus.Succeeded()

    sim.set_monitor(monitor)
    sim.Initialize()
    sim.AdvanceTo(scenario.simulation.duration_s)
    series = {
        k: (log.FindLog(ctx).sample_times().copy(), log.FindLog(ctx).data().copy()) for k, log in built.loggers.items()
    }
    return series, {k: [v for _, v in sorted(d.items())] for k, d in seen.items()}, built.lidars[0].X_BS, loc.prior_map


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    s = load_scenario(GARAGE, "garage_drive", OVERRIDES)
    series, msgs, X_BS, built_map = simulate_and_record(s)
    d = tmp_path_factory.mktemp("bag")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(built_map.points))
    cloud.normals = o3d.utility.Vector3dVector(built_map.normals)
    o3d.io.write_point_cloud(str(d / "prior_map.pcd"), cloud)
    tt, truth = series["truth_pose"]
    ego = series["ego_state"][1]
    streams = {
        "/velodyne_points": (
            "sensor_msgs/msg/PointCloud2",
            [(sc.stamp, cloud_msg(sc, sc.stamp)) for sc in msgs["scan"]],
        ),
        "/imu/data": ("sensor_msgs/msg/Imu", [(r[6], imu_msg(r)) for r in msgs["imu"]]),
        "/gnss/fix": ("sensor_msgs/msg/NavSatFix", [(r[6], fix_msg(r)) for r in msgs["gnss"]]),
        "/ground_truth/odom": (
            "nav_msgs/msg/Odometry",
            [(t, odom_msg(t, truth[:, k], np.array([ego[3, k], ego[4, k], 0.0]))) for k, t in enumerate(tt)],
        ),
    }
    write_bag(d / "drive", streams)
    return s, series, X_BS, d


def extrinsics_text(X_BS) -> str:
    rpy = np.degrees(RollPitchYaw(X_BS.rotation()).vector())
    return " ".join(repr(float(v)) for v in (*X_BS.translation(), *rpy))


def test_round_trip_offline_rmse_within_1cm_of_the_simulation(drive, tmp_path):
    s, series, X_BS, d = drive
    in_sim = stats("all", errors(series)[3]).horizontal_rmse_m
    out = tmp_path / "out"
    code = main(
        [
            "localize",
            str(d / "drive"),
            "--map",
            str(d / "prior_map.pcd"),
            *HAND_WRITTEN_ORIGIN,
            "--config",
            str(GARAGE),
            "--scenario",
            "garage_drive",
            "--truth-topic",
            "/ground_truth/odom",
            "--extrinsics",
            extrinsics_text(X_BS),
            "--out",
            str(out),
        ]
    )
    assert code == 0
    summary = json.loads((out / "stats.json").read_text())
    offline = summary["runs"][0]["horizontal_rmse_m"]
    print(f"horizontal RMSE: offline {offline:.5f} m, in simulation {in_sim:.5f} m")
    assert abs(offline - in_sim) <= 0.01
    assert summary["deskewed"] and summary["matcher_rejected"] == 0
    for f in ("estimate.tum", "truth.tum", "table.txt", "path.png", "error.png"):
        assert (out / f).is_file()


def test_round_trip_through_lbdrake_run_bag(tmp_path):
    """The exporter's bag (``lbdrake run --bag``: its prior_map.pcd, /tf_static lidar mount and
    origin in metadata.yaml) localized with nothing else given but the truth topic."""
    run, bag = tmp_path / "run", tmp_path / "bag"
    assert (
        main(
            [
                "run",
                str(GARAGE),
                "--scenario",
                "garage_drive",
                *(a for o in OVERRIDES for a in ("--set", o)),
                "--out",
                str(run),
                "--bag",
                str(bag),
            ]
        )
        == 0
    )
    in_sim = json.loads((run / "summary.json").read_text())["localization_rmse_m"]
    out = tmp_path / "loc"
    assert (
        main(
            [
                "localize",
                str(bag),
                "--map",
                str(bag / "prior_map.pcd"),
                "--truth-topic",
                "/ground_truth/odom",
                "--config",
                str(GARAGE),
                "--scenario",
                "garage_drive",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    summary = json.loads((out / "stats.json").read_text())
    offline = summary["runs"][0]["horizontal_rmse_m"]
    print(f"lbdrake run --bag: horizontal RMSE offline {offline:.5f} m, in simulation {in_sim:.5f} m")
    assert abs(offline - in_sim) <= 0.01
    assert summary["topics"]["lidar"].startswith("/lidar/") and summary["gnss_fixes"] > 0


# -- bad input: one line naming the file and the topic or field, before anything runs -----------


def _tiny_scan(n=200):
    from lbdrake.messages import LidarScan

    rng = np.random.default_rng(0)
    xyz = rng.uniform(-10, 10, (n, 3)).astype(np.float32)
    z = np.zeros(n, np.float32)
    return LidarScan(
        "lidar",
        0.0,
        xyz,
        z + 0.5,
        np.zeros(n, np.uint16),
        np.linspace(0, 0.099, n).astype(np.float32),
        np.linalg.norm(xyz, axis=1).astype(np.float32),
    )


def _tiny_bag(path, imu_times=(0.0, 0.005, 0.01, 0.015), cloud_fields=None, topics=("/points", "/imu")):
    streams = {}
    if "/points" in topics:
        fields = cloud_fields or ("x", "y", "z", "intensity", "ring", "time")
        streams["/points"] = (
            "sensor_msgs/msg/PointCloud2",
            [(t, cloud_msg(_tiny_scan(), t, fields)) for t in (0.0, 0.1)],
        )
    for name in topics:
        if name.startswith("/imu"):
            # Logged in order (the bag's receive times increase), whatever the header stamps say.
            streams[name] = (
                "sensor_msgs/msg/Imu",
                [(0.005 * k, imu_msg([0, 0, 9.81, 0, 0, 0, t])) for k, t in enumerate(imu_times)],
            )
    write_bag(path, streams)
    return path


@pytest.fixture(scope="module")
def good_map(tmp_path_factory):
    """A 20 x 20 m room, 3 m high, sampled every 0.25 m (dense enough for NDT's 1 m cells)."""
    p = tmp_path_factory.mktemp("map") / "map.pcd"
    u = np.arange(-10, 10.001, 0.25)
    h = np.arange(0, 3.001, 0.25)
    floor = np.array([(x, y, 0.0) for x in u for y in u])
    walls = np.array([pt for a in u for z in h for pt in ((a, -10, z), (a, 10, z), (-10, a, z), (10, a, z))])
    pts = np.concatenate([floor, walls])
    o3d.io.write_point_cloud(str(p), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    return p


def _localize_error(capsys, tmp_path, bag, map_path, *extra) -> str:
    code = main(
        [
            "localize",
            str(bag),
            "--map",
            str(map_path),
            "--extrinsics",
            "0 0 0 0 0 0",
            "--initial-pose",
            "0 0 0 0 0 0",
            "--out",
            str(tmp_path / "out"),
            *extra,
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written
    return err


def test_a_bag_without_the_lidar_topic_is_named(capsys, tmp_path, good_map):
    bag = _tiny_bag(tmp_path / "bag", topics=("/imu",))
    err = _localize_error(capsys, tmp_path, bag, good_map)
    assert str(bag) in err and "sensor_msgs/msg/PointCloud2" in err and "/imu" in err


def test_an_asked_topic_missing_from_the_bag_is_named(capsys, tmp_path, good_map):
    bag = _tiny_bag(tmp_path / "bag")
    err = _localize_error(capsys, tmp_path, bag, good_map, "--imu-topic", "/imu/data")
    assert str(bag) in err and "'/imu/data'" in err and "--imu-topic" in err


def test_two_imu_topics_are_ambiguous(capsys, tmp_path, good_map):
    bag = _tiny_bag(tmp_path / "bag", topics=("/points", "/imu", "/imu2"))
    err = _localize_error(capsys, tmp_path, bag, good_map)
    assert str(bag) in err and "/imu, /imu2" in err and "--imu-topic" in err


def test_a_cloud_without_z_is_named(capsys, tmp_path, good_map):
    bag = _tiny_bag(tmp_path / "bag", cloud_fields=("x", "y", "intensity", "ring", "time"))
    err = _localize_error(capsys, tmp_path, bag, good_map)
    assert str(bag) in err and "'/points'" in err and "no 'z' field" in err


def test_per_point_times_not_in_seconds_of_one_revolution_are_named(capsys, tmp_path, good_map):
    # Times in nanoseconds (or absolute) in the 'time' field would make deskew move every point
    # by nonsense: one line naming the topic.
    import dataclasses as dc

    scan = _tiny_scan()
    scan = dc.replace(scan, time=(scan.time * 1e9).astype(np.float32))
    write_bag(
        tmp_path / "bag",
        {
            "/points": ("sensor_msgs/msg/PointCloud2", [(0.0, cloud_msg(scan, 0.0, ("x", "y", "z", "time")))]),
            "/imu": ("sensor_msgs/msg/Imu", [(0.005 * k, imu_msg([0, 0, 9.81, 0, 0, 0, 0.005 * k])) for k in range(4)]),
        },
    )
    err = _localize_error(capsys, tmp_path, tmp_path / "bag", good_map)
    assert "'/points'" in err and "not seconds within one revolution" in err


def test_fixes_without_the_maps_origin_are_named(capsys, tmp_path, good_map):
    # A bag not written by lbdrake carries no geodetic origin of the map: a guessed one would
    # put the fixes anywhere on Earth.
    write_bag(
        tmp_path / "bag",
        {
            "/points": ("sensor_msgs/msg/PointCloud2", [(0.0, cloud_msg(_tiny_scan(), 0.0, ("x", "y", "z", "time")))]),
            "/imu": ("sensor_msgs/msg/Imu", [(0.005 * k, imu_msg([0, 0, 9.81, 0, 0, 0, 0.005 * k])) for k in range(4)]),
            "/fix": ("sensor_msgs/msg/NavSatFix", [(0.0, fix_msg([0.0, 0.0, 0.0, 0.5, 0.5, 1.0, 0.0]))]),
        },
    )
    err = _localize_error(capsys, tmp_path, tmp_path / "bag", good_map)
    assert "'/fix'" in err and "give --origin" in err


def test_imu_stamps_going_back_are_named(capsys, tmp_path, good_map):
    bag = _tiny_bag(tmp_path / "bag", imu_times=(0.0, 0.005, 0.01, 0.008, 0.015))
    err = _localize_error(capsys, tmp_path, bag, good_map)
    assert str(bag) in err and "'/imu'" in err and "do not increase" in err


@pytest.mark.parametrize("content", [b"", b"not a point cloud\n", b"# .PCD v0.7\nFIELDS x y z\nPOINTS 0\nDATA ascii\n"])
def test_a_map_that_does_not_parse_or_is_empty_is_named(capsys, tmp_path, content):
    bag = _tiny_bag(tmp_path / "bag")
    bad = tmp_path / "map.pcd"
    bad.write_bytes(content)
    err = _localize_error(capsys, tmp_path, bag, bad)
    assert str(bad) in err and "points" in err


def test_a_missing_map_and_a_bad_bag_path_are_named(capsys, tmp_path, good_map):
    bag = _tiny_bag(tmp_path / "bag")
    assert "no such map file" in _localize_error(capsys, tmp_path, bag, tmp_path / "nope.pcd")
    not_a_bag = tmp_path / "file.txt"
    not_a_bag.write_text("hello")
    assert str(not_a_bag) in _localize_error(capsys, tmp_path, not_a_bag, good_map)


def test_the_reader_converts_the_velodyne_layout(tmp_path):
    bag = _tiny_bag(tmp_path / "bag")
    rec = read_recording(bag, Topics())
    scan = _tiny_scan()
    assert rec.topics == {"lidar": "/points", "imu": "/imu", "gnss": None, "truth": None}
    assert rec.point_time and rec.scan_period_s == pytest.approx(0.1) and len(rec.scans) == 2
    np.testing.assert_array_equal(rec.scans[1].xyz, scan.xyz)
    np.testing.assert_array_equal(rec.scans[1].time, scan.time)
    assert rec.scans[1].stamp == pytest.approx(0.1) and rec.imu[:, 6] == pytest.approx([0, 0.005, 0.01, 0.015])
    assert parse_pose("--x", "1 2 3 0 0 90").translation() == pytest.approx([1, 2, 3])
    with pytest.raises(ScenarioError, match="--x"):
        parse_pose("--x", "1 2 3")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--extrinsics", "0 0 0"], "--extrinsics: expected 'x y z roll pitch yaw'"),
        (["--origin", "95 0 0"], "--origin: expected 'latitude longitude altitude'"),
        (["--scenario", "garage_drive"], "--scenario and --set need --config FILE"),
        (["--config", str(GARAGE)], "needs --scenario NAME"),
    ],
)
def test_bad_arguments_are_named(capsys, tmp_path, good_map, argv, needle):
    bag = _tiny_bag(tmp_path / "bag")
    code = main(
        ["localize", str(bag), "--map", str(good_map), "--out", str(tmp_path / "out"), *HAND_WRITTEN_ORIGIN, *argv]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and needle in err, err


def test_without_ground_truth_only_the_estimate_is_written(tmp_path, good_map):
    bag = _tiny_bag(tmp_path / "bag", imu_times=tuple(0.005 * k for k in range(60)))
    out = tmp_path / "out"
    assert (
        main(
            [
                "localize",
                str(bag),
                "--map",
                str(good_map),
                "--extrinsics",
                "0 0 0.5 0 0 0",
                "--initial-pose",
                "1 2 0 0 0 30",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = np.loadtxt(out / "estimate.tum")
    assert rows.shape[1] == 8 and rows[0, 1:3] == pytest.approx([1, 2], abs=1e-3)
    assert not (out / "truth.tum").exists() and json.loads((out / "stats.json").read_text())["scans"] == 2
