"""ROS 2 bags of a run (lbdrake run --bag): a short connected condition-3 run on the sensor
stack read back with rosbags' Reader (topics, counts from the configured rates, stamps, the
PointCloud2 layout, the TF tree, a scan round trip); the car park's EKF odometry and prior
map; the message conversions; --bag's argument checks."""

import math
from collections import defaultdict

import numpy as np
import open3d as o3d
import pytest
import yaml
from pydrake.systems.analysis import Simulator
from rosbags.rosbag2 import Reader

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.cli import main
from lbdrake.io import ros_messages as rm
from lbdrake.io.bag_recorder import ORIGIN_KEY, BagConfig
from lbdrake.io.stages import PRIOR_MAP_FILE
from lbdrake.messages import LidarScan
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate

FILE = SCENARIOS / "blind_corner.yaml"
DURATION_S = 1.0
SETS = ["policy: connected", "perception_source: sensors", f"simulation.duration_s: {DURATION_S}", "gnss.enabled: true"]
PointField = rm.PointField


def read_bag(path) -> tuple[dict, dict, dict]:
    """{topic: msgtype}, {topic: [(log time ns, message)]} and the metadata's custom_data."""
    types, msgs = {}, defaultdict(list)
    with Reader(path) as reader:
        for c in reader.connections:
            types[c.topic] = c.msgtype
        for c, t_ns, raw in reader.messages():
            msgs[c.topic].append((t_ns, rm.deserialize(raw, c.msgtype)))
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return types, dict(msgs), info.get("custom_data") or {}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The run with its bag; the simulator's context at the end (to compare the last scan)."""
    s = load_scenario(FILE, "condition_3", SETS)
    path = tmp_path_factory.mktemp("bag") / "bag"
    built = build(s, bag=BagConfig(path=str(path)))
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    sim.Initialize()
    sim.AdvanceTo(DURATION_S)
    built.bag.close()
    return s, built, ctx, read_bag(path)


def expected_counts(s, built) -> dict:
    """Messages per topic from the scenario's rates over DURATION_S. A publish sees the state
    before the updates at its instant: a sample stamped k / f is recorded at (k + 1) / f, so a
    producer's samples count floor(D f); what is stamped with the recording time (images,
    odometry, TF, markers at the controller's rate) counts floor(D f) + 1 (t = 0 included). A
    scan is published at the first slice after its revolution, recorded at the next slice."""
    n = lambda f, eps=1e-9: math.floor(DURATION_S * f + eps)
    lidar = s.ego.lidars[0].resolved()
    slice_dt = 1.0 / lidar.rotation_rate_hz / s.ego.lidars[0].slices_per_revolution
    control = n(s.controller.rate_hz) + 1
    return {
        f"/lidar/{s.ego.lidars[0].name}/points": math.floor((DURATION_S - 1.5 * slice_dt) * lidar.rotation_rate_hz),
        "/imu/data": n(s.ego.imu.rate_hz),
        "/gnss/fix": n(s.gnss.rate_hz),
        "/pole_camera/image_raw": n(s.infrastructure_camera.rate_hz) + 1,
        "/pole_camera/camera_info": n(s.infrastructure_camera.rate_hz) + 1,
        **{
            f"/{s.ego.stereo.name}_{side}/{kind}": n(s.ego.stereo.rate_hz) + 1
            for side in ("left", "right")
            for kind in ("image_raw", "camera_info")
        },
        "/ground_truth/odom": control,
        "/localization/odom": control,
        "/tf": control,
        "/perception/obstacles": control,
        "/v2i/tracks": control,
        "/controller/mode": control,
        "/tf_static": 1,
        "/planning/conflict_zones": 1,
    }


def test_every_topic_is_there_with_its_type_and_count(run):
    s, built, _, (types, msgs, custom) = run
    expected = expected_counts(s, built)
    kinds = {
        "points": "sensor_msgs/msg/PointCloud2",
        "/imu/data": "sensor_msgs/msg/Imu",
        "/gnss/fix": "sensor_msgs/msg/NavSatFix",
        "image_raw": "sensor_msgs/msg/Image",
        "camera_info": "sensor_msgs/msg/CameraInfo",
        "odom": "nav_msgs/msg/Odometry",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
    }
    assert set(types) == set(expected)
    for topic, msgtype in types.items():
        want = next(
            (v for k, v in kinds.items() if topic == k or topic.endswith("/" + k.strip("/"))),
            "visualization_msgs/msg/MarkerArray",
        )
        assert msgtype == want, topic
        assert len(msgs.get(topic, [])) == expected[topic], topic
    assert custom[ORIGIN_KEY].split() == [
        repr(v) for v in (BagConfig().origin.lat_deg, BagConfig().origin.lon_deg, BagConfig().origin.alt_m)
    ]


def _header_stamp(msg) -> float:
    if hasattr(msg, "header"):
        return rm.stamp_s(msg.header.stamp)
    items = getattr(msg, "transforms", None) or msg.markers
    return rm.stamp_s(items[0].header.stamp)


def test_stamps_increase_per_topic_and_are_the_log_times(run):
    _, _, _, (_, msgs, _) = run
    for topic, items in msgs.items():
        stamps = [_header_stamp(m) for _, m in items]
        assert all(b > a for a, b in zip(stamps, stamps[1:])), topic
        assert [t for t, _ in items] == [int(round(x * 1e9)) for x in stamps], topic
    imu = [_header_stamp(m) for _, m in msgs["/imu/data"]]
    assert imu == pytest.approx(np.arange(len(imu)) / 200.0, abs=1e-9)


def test_pointcloud2_has_the_velodyne_fields_and_round_trips_the_scan(run):
    s, built, ctx, (_, msgs, _) = run
    lidar = built.lidars[0]
    clouds = [m for _, m in msgs[f"/lidar/{lidar.get_name()}/points"]]
    period = 1.0 / lidar.spec.rotation_rate_hz
    for k, c in enumerate(clouds):
        assert [(f.name, f.offset, f.datatype, f.count) for f in c.fields] == [
            ("x", 0, PointField.FLOAT32, 1),
            ("y", 4, PointField.FLOAT32, 1),
            ("z", 8, PointField.FLOAT32, 1),
            ("intensity", 12, PointField.FLOAT32, 1),
            ("ring", 16, PointField.UINT16, 1),
            ("time", 18, PointField.FLOAT32, 1),
        ]
        assert (c.point_step, c.height, c.row_step, c.is_bigendian) == (22, 1, 22 * c.width, False)
        assert c.header.frame_id == lidar.get_name()
        assert rm.stamp_s(c.header.stamp) == pytest.approx(k * period, abs=1e-9)  # the scan start
    # The last recorded cloud is the scan the lidar holds at the end.
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    assert rm.stamp_s(clouds[-1].header.stamp) == pytest.approx(scan.stamp, abs=1e-9) and len(scan) > 1000
    xyz, intensity, ring, time = rm.read_pointcloud2(clouds[-1])
    np.testing.assert_array_equal(xyz, scan.xyz)
    np.testing.assert_array_equal(intensity, scan.intensity)
    np.testing.assert_array_equal(ring, scan.ring)
    np.testing.assert_array_equal(time, scan.time)
    assert (xyz.dtype, intensity.dtype, ring.dtype, time.dtype) == (np.float32, np.float32, np.uint16, np.float32)
    assert 0.0 <= time.min() and time.max() < period


def test_tf_tree_connects_map_to_every_sensor_frame(run):
    _, built, _, (_, msgs, _) = run
    parent = {}
    for topic in ("/tf_static", "/tf"):
        for _, m in msgs[topic]:
            for tf in m.transforms:
                assert parent.setdefault(tf.child_frame_id, tf.header.frame_id) == tf.header.frame_id
    frames = {m.header.frame_id for topic, items in msgs.items() for _, m in items[:1] if hasattr(m, "header")}
    frames |= {"base_link"}
    assert {"top_lidar", "imu", "gnss", "pole_camera_optical", "stereo_left_optical", "stereo_right_optical"} <= frames

    def root(frame):
        seen = [frame]
        while seen[-1] in parent:
            seen.append(parent[seen[-1]])
        return seen

    for f in frames:
        assert root(f)[-1] == "map", (f, root(f))
    assert root("top_lidar") == ["top_lidar", "base_link", "odom", "map"]
    # The static lidar transform is its mount, base_link -> odom the true pose.
    (static,) = [tf for _, m in msgs["/tf_static"] for tf in m.transforms if tf.child_frame_id == "top_lidar"]
    X = rm.transform_from_msg(static.transform)
    assert X.IsNearlyEqualTo(built.lidars[0].X_BS, 1e-9)


def test_images_camera_info_navsatfix_and_odometry_carry_the_scenario(run):
    s, _, _, (_, msgs, _) = run
    cam = s.infrastructure_camera
    img = msgs["/pole_camera/image_raw"][5][1]
    assert (img.width, img.height, img.encoding, img.step) == (cam.width, cam.height, "rgb8", 3 * cam.width)
    assert img.data.reshape(cam.height, cam.width, 3).std() > 5  # a rendered scene, not blank
    info = msgs["/stereo_right/camera_info"][0][1]
    st = s.ego.stereo
    np.testing.assert_allclose(info.k.reshape(3, 3), [[st.fx, 0, st.cx], [0, st.fy, st.cy], [0, 0, 1]])
    assert info.p[3] == pytest.approx(-st.fx * st.baseline_m)
    origin = BagConfig().origin
    truth = {round(rm.stamp_s(m.header.stamp), 6): m.pose.pose.position for _, m in msgs["/ground_truth/odom"]}
    for _, fix in msgs["/gnss/fix"]:
        assert fix.status.status == rm.NavSatStatus.STATUS_FIX and fix.position_covariance[0] == pytest.approx(0.09)
        p = origin.to_enu(fix.latitude, fix.longitude, fix.altitude)
        q = truth[round(rm.stamp_s(fix.header.stamp), 6)]
        assert math.hypot(p[0] - q.x, p[1] - q.y) < 5 * s.gnss.sigma_horizontal_m
    ekf = [m for _, m in msgs["/localization/odom"]]
    assert ekf[-1].header.frame_id == "map" and ekf[-1].child_frame_id == "base_link"
    assert ekf[-1].pose.covariance[0] > 0
    assert (
        math.hypot(
            ekf[-1].pose.pose.position.x - truth[round(rm.stamp_s(ekf[-1].header.stamp), 6)].x,
            ekf[-1].pose.pose.position.y - truth[round(rm.stamp_s(ekf[-1].header.stamp), 6)].y,
        )
        < 0.2
    )
    mode = msgs["/controller/mode"][-1][1].markers[0]
    assert mode.type == rm.Marker.TEXT_VIEW_FACING and mode.text.split()[0] in ("CRUISE", "SLOW", "STOP")


def test_garage_drive_records_ekf_odometry_and_the_prior_map(tmp_path):
    # The runner's path: simulate() closes the bag; the prior map goes beside the .mcap.
    s = load_scenario(SCENARIOS / "parking_garage.yaml", "garage_drive", ["simulation.duration_s: 0.3"])
    r = simulate(s, bag=BagConfig(path=str(tmp_path / "bag")))
    types, msgs, _ = read_bag(tmp_path / "bag")
    assert types["/localization/odom"] == "nav_msgs/msg/Odometry"
    assert len(msgs["/localization/odom"]) == math.floor(0.3 * s.controller.rate_hz + 1e-9) + 1
    pcd = o3d.io.read_point_cloud(str(tmp_path / "bag" / PRIOR_MAP_FILE))
    prior = r.built.localization.prior_map
    assert len(pcd.points) == len(prior.points) and pcd.has_normals()
    np.testing.assert_allclose(np.asarray(pcd.points), prior.points, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Conversions


def test_pointcloud2_round_trip_through_cdr():
    rng = np.random.default_rng(0)
    n = 500
    scan = LidarScan(
        "top_lidar",
        1.25,
        rng.normal(size=(n, 3)).astype(np.float32),
        rng.random(n).astype(np.float32),
        rng.integers(0, 16, n).astype(np.uint16),
        np.sort(rng.random(n)).astype(np.float32) * 0.1,
        np.zeros(n, np.float32),
    )
    msg = rm.deserialize(rm.serialize(rm.scan_to_pointcloud2(scan, "top_lidar")), "sensor_msgs/msg/PointCloud2")
    back = rm.pointcloud2_to_scan(msg)
    assert back.sensor == "top_lidar" and back.stamp == 1.25
    for a in ("xyz", "intensity", "ring", "time"):
        np.testing.assert_array_equal(getattr(back, a), getattr(scan, a))
    np.testing.assert_allclose(back.range, np.linalg.norm(scan.xyz, axis=1), rtol=1e-6)
    empty = rm.read_pointcloud2(rm.scan_to_pointcloud2(LidarScan.empty("x"), "x"))
    assert [len(a) for a in empty] == [0, 0, 0, 0]


def test_local_origin_round_trips_and_no_fix_is_reported():
    o = rm.LocalOrigin()
    p = np.array([123.4, -56.7, 3.2])
    lat, lon, alt = o.to_geodetic(p)
    np.testing.assert_allclose(o.to_enu(lat, lon, alt), p, atol=1e-6)
    assert o.to_geodetic([0, 0, 0]) == pytest.approx((o.lat_deg, o.lon_deg, o.alt_m), abs=1e-9)
    # 100 m north is 100 / 111.2 km of latitude there.
    assert o.to_geodetic([0, 100, 0])[0] - o.lat_deg == pytest.approx(100 / 111_200, rel=2e-3)
    fix = rm.navsatfix_msg([1, 2, 3, 0.0, 0.3, 0.5, 2.0], "gnss", o)
    assert fix.status.status == rm.NavSatStatus.STATUS_NO_FIX and math.isnan(fix.latitude)
    assert fix.position_covariance_type == rm.NavSatFix.COVARIANCE_TYPE_UNKNOWN


# ---------------------------------------------------------------------------------------------
# --bag


def test_bag_path_that_exists_or_cannot_be_written_is_one_line_before_the_run(tmp_path, capsys):
    (tmp_path / "old_bag").mkdir()
    (tmp_path / "a_file").write_text("")
    for bag, why in ((tmp_path / "old_bag", "exists already"), (tmp_path / "a_file" / "bag", "is a file")):
        assert (
            main(["run", str(FILE), "--scenario", "condition_3", "--out", str(tmp_path / "out"), "--bag", str(bag)])
            == 2
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--bag" in err[0] and why in err[0]
    assert not (tmp_path / "out").exists()


def test_export_records_the_bag_of_a_finished_run_and_checks_it_is_that_run(tmp_path, capsys):
    # lbdrake export re-runs the run folder's resolved scenario with the recorder: same scenario
    # and seed, same run (its outcome equals summary.json), now with a bag.
    out = tmp_path / "run"
    sets = ["policy: onboard", "perception_source: oracle", "localization: ground_truth", "simulation.duration_s: 0.5"]
    assert (
        main(["run", str(FILE), "--scenario", "condition_3", *sum((["--set", x] for x in sets), []), "--out", str(out)])
        == 0
    )
    assert main(["export", str(out)]) == 0
    topics, msgs, _ = read_bag(out / "bag")
    assert "/ground_truth/odom" in topics and len(msgs["/ground_truth/odom"]) > 0
    assert "warning" not in capsys.readouterr().err
    # An edited summary is a run this scenario does not give: said, exit 1.
    summary = out / "summary.json"
    summary.write_text(summary.read_text().replace('"seed": 3', '"seed": 4'))
    assert main(["export", str(out), "--bag", str(tmp_path / "bag2")]) == 1
    err = capsys.readouterr().err
    assert "differs from" in err and "in seed" in err
    assert main(["export", str(tmp_path)]) == 2  # not a run folder
