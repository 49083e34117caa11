"""The lidar obstacle detector through its ports: clustering and centroids, RANSAC ground removal,
every scan released at its capture time + the processing latency (5, 10, 20 Hz, latency below and
above the period; a bounded queue drops and counts), scans placed with the pose at their capture
time, walls split into static cells, track confirmation, the L-shape yaw of a rotated box; walls
seen at a grazing angle make no moving tracks while a crossing box does; stereo outliers do not
make a passing object a wall, and stereo alone makes no structure."""

import dataclasses as dc
import math

import numpy as np
import pytest
from lidar_scenes import first_scan, lidar_detector_rig, lidar_rig
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from lbdrake.control.collision_aware_controller import ControllerConfig
from lbdrake.mapping.prior_map import PriorMapConfig, build_prior_map
from lbdrake.messages import STEREO_RING_OFFSET, LidarScan
from lbdrake.perception.deskew import deskew, sensor_twist
from lbdrake.perception.latency_queue import QueueStats
from lbdrake.perception.obstacle_detector import ObstacleDetector, ObstacleDetectorConfig, body_pose_at, structure_id
from lbdrake.perception.tracking import TrackerConfig
from lbdrake.sensors.lidar import LidarConfig, MountConfig

MOUNT = MountConfig(xyz=[0, 0, 0.8], rpy_deg=[0, 0, 0])


def _scan_of(shapes, **lidar):
    """The first scan of a resting lidar 0.8 m above the ground at the origin."""
    sim, lidar_sys, _ = lidar_rig(LidarConfig(mount=MOUNT, **lidar), shapes, ground=True)
    return first_scan(sim, lidar_sys), lidar_sys.X_BS


def _detect(config, scan, X_BS, t=None, detector=None, ctx=None, state=(0, 0, 0, 0, 0, 0)):
    """One forced update of a detector (a new one unless given) at time t (default: the scan's
    end, its capture time) on ``scan``, the vehicle's estimated state ``state``."""
    t = scan.stamp + scan.period_s if t is None else t
    if detector is None:
        detector = ObstacleDetector(config, X_BS, rate_hz=10.0)
        ctx = detector.CreateDefaultContext()
    ctx.SetTime(t)
    detector.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(scan))
    detector.GetInputPort("ego_state").FixValue(ctx, np.asarray(state, float))
    detector.ExecuteForcedEvents(ctx)
    return list(detector.GetOutputPort("obstacles").Eval(ctx)), detector, ctx


def test_detector_finds_separated_boxes_with_centroids_within_5_cm():
    centres = [(4.0, 4.0), (-4.0, 5.0), (5.0, -3.0), (-3.0, -4.0)]
    shapes = [(f"box{i}", Box(0.6, 0.6, 1.2), RigidTransform([x, y, 0.6])) for i, (x, y) in enumerate(centres)]
    scan, X_BS = _scan_of(shapes)
    obstacles, _, _ = _detect(ObstacleDetectorConfig(processing_latency_s=0.0), scan, X_BS)
    assert len(obstacles) == len(centres)
    for c in centres:
        d = min(math.dist(o.p_W, c) for o in obstacles)
        assert d < 0.05
    for o in obstacles:
        assert o.half_extents == pytest.approx((0.3, 0.3), abs=0.05) and not o.static


def test_detector_ground_removal_by_ransac_gives_the_same_boxes():
    shapes = [("box", Box(0.6, 0.6, 1.2), RigidTransform([4.0, 4.0, 0.6]))]
    scan, X_BS = _scan_of(shapes)
    obstacles, _, _ = _detect(ObstacleDetectorConfig(ground_removal="ransac", processing_latency_s=0.0), scan, X_BS)
    assert len(obstacles) == 1 and math.dist(obstacles[0].p_W, (4.0, 4.0)) < 0.05


BOX = [("box", Box(0.6, 0.6, 1.2), RigidTransform([4.0, 1.0, 0.6]))]


def test_a_scan_is_delivered_once_its_capture_time_plus_the_latency_has_passed():
    # The default 10 Hz rate, a latency below its period. The scan is fixed on the input so that
    # it ends (its capture time) at the detector's first tick, t = 0.
    latency = 0.05
    config = ObstacleDetectorConfig(processing_latency_s=latency)
    scan, X_BS = _scan_of(BOX)
    scan = dc.replace(scan, stamp=-scan.period_s)
    detector = ObstacleDetector(config, X_BS, rate_hz=10.0)
    sim = Simulator(detector)
    ctx = sim.get_mutable_context()
    detector.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(scan))
    detector.GetInputPort("ego_state").FixValue(ctx, np.zeros(6))
    captured = scan.stamp + scan.period_s
    out = lambda: list(detector.GetOutputPort("obstacles").Eval(ctx))
    sim.Initialize()
    for t in (0.0, 0.5 * latency, latency - 1e-3):
        sim.AdvanceTo(captured + t)
        assert out() == [], f"delivered {t} s after capture, before the {latency} s latency"
    sim.AdvanceTo(captured + latency)
    (ob,) = out()
    assert ob.stamp == pytest.approx(captured) and math.dist(ob.p_W, (4.0, 1.0)) < 0.05
    # It stays on the output through the next ticks (the same scan is not processed twice).
    sim.AdvanceTo(captured + 0.25)
    assert [o.id for o in out()] == [ob.id]


@pytest.mark.parametrize("latency", [0.05, 0.15])
def test_in_a_diagram_a_scan_is_released_at_capture_plus_latency_or_at_the_tick_that_took_it(latency):
    # The lidar publishes its first revolution (stamp 0, captured by 1/f) at the first slice of the
    # next one, half a slice period later; the detector, ticking at the lidar's rate from t = 0,
    # takes it up at its next tick. Its result is released processing_latency_s after the capture,
    # or at that tick if the scan waited longer for it: 0.05 s (the tick), 0.15 s (the latency).
    sim, lidar, detector = lidar_detector_rig(
        LidarConfig(mount=MOUNT), BOX, ObstacleDetectorConfig(processing_latency_s=latency)
    )
    period = 1.0 / lidar.spec.rotation_rate_hz
    published = period + 0.5 * period / lidar.pattern.slices
    tick = math.ceil(published / period - 1e-9) * period
    release = max(period + latency, tick)
    ctx = sim.get_mutable_context()
    out = lambda: list(detector.GetOutputPort("obstacles").Eval(detector.GetMyContextFromRoot(ctx)))
    for t in (period, published, release - 1e-3):
        sim.AdvanceTo(t)
        assert out() == [], f"delivered at {t:.3f} s"
    # (A periodic update at t takes effect as the simulator steps past t.)
    sim.AdvanceTo(release + 1e-6)
    (ob,) = out()
    assert ob.stamp == pytest.approx(period)  # the capture time: the scan's end
    assert math.dist(ob.p_W, (4.0, 1.0)) < 0.05


def test_a_wall_is_split_into_static_cells_no_longer_than_the_cell_size():
    # A 7.9 m wall face at x = 3.5: longer than max_cluster_extent_m (the largest object without
    # a map), so structure, one static obstacle per occupied 1 m grid cell: y cells -4 .. 3, all
    # in the x cell 3.
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    cell = config.structure_cell_m
    half_y = 3.95
    assert 2 * half_y > config.max_cluster_extent_m
    wall = [("wall", Box(0.2, 2 * half_y, 1.5), RigidTransform([3.6, 0.0, 0.75]))]
    scan, X_BS = _scan_of(wall, range_noise=False)
    obstacles, _, _ = _detect(config, scan, X_BS)
    assert all(o.static for o in obstacles)
    cells = sorted((math.floor(o.p_W[0] / cell), math.floor(o.p_W[1] / cell)) for o in obstacles)
    assert cells == [(3, k) for k in range(math.floor(-half_y / cell), math.floor(half_y / cell) + 1)]
    for o in obstacles:
        lo = np.subtract(o.p_W, o.half_extents)
        hi = np.add(o.p_W, o.half_extents)
        k = np.floor(np.asarray(o.p_W) / cell)
        # Each footprint lies in its own cell (the 0.05 m half extent floor aside) ...
        assert np.all(lo >= k * cell - 1e-6) and np.all(hi <= (k + 1) * cell + 1e-6)
        assert max(o.half_extents) <= cell / 2 + 1e-6
        assert o.p_W[0] == pytest.approx(3.5, abs=0.05 + 1e-6)  # on the face (0.05: the extent floor)
        assert o.id == structure_id(o.p_W, cell) and o.yaw == 0.0
    # ... and the cells cover the face from end to end.
    y_lo = min(o.p_W[1] - o.half_extents[1] for o in obstacles)
    y_hi = max(o.p_W[1] + o.half_extents[1] for o in obstacles)
    assert y_lo == pytest.approx(-half_y, abs=0.05) and y_hi == pytest.approx(half_y, abs=0.05)
    assert len({o.id for o in obstacles}) == len(obstacles)


def test_clusters_kept_are_those_with_enough_points_and_rings_or_stereo_points():
    """Counted for every cluster at once, checked cluster by cluster: its points in index order,
    its number of distinct lidar rings; kept with >= min_points and >= min_rings lidar rings or
    >= min_stereo_points stereo points; noise (-1) never."""
    from lbdrake.perception.obstacle_detector import _clusters_kept

    config = ObstacleDetectorConfig()
    rng = np.random.default_rng(11)
    label = rng.integers(-1, 40, 5000)
    # Some clusters of stereo points only, some of few rings, some tiny.
    rings = np.where(label % 5 == 0, STEREO_RING_OFFSET + rng.integers(0, 3, 5000), rng.integers(0, 16, 5000))
    rings = np.where(label % 7 == 1, rings % 2, rings).astype(np.uint16)
    for tiny in (3, 4):  # three points each
        label[np.flatnonzero(label == tiny)[3:]] = -1
    got = {int(label[idx[0]]): (idx, n) for idx, n in _clusters_kept(label, rings, config)}
    expected = {}
    for lab in range(label.max() + 1):
        idx = np.flatnonzero(label == lab)
        r = rings[idx]
        lidar_rings = len(np.unique(r[r < STEREO_RING_OFFSET]))
        stereo = int(np.count_nonzero(r >= STEREO_RING_OFFSET))
        if len(idx) >= config.min_points and (lidar_rings >= config.min_rings or stereo >= config.min_stereo_points):
            expected[lab] = (idx, lidar_rings)
    assert got.keys() == expected.keys()
    assert {1, 3, 4, 5} - set(got) == {1, 3, 4}  # two rings; too few points; stereo alone is kept
    for lab, (idx, n) in expected.items():
        assert np.array_equal(got[lab][0], idx) and got[lab][1] == n


def test_prior_structure_direction_on_is_the_brute_force_answer():
    """On a map of two noisy walls, clusters on them, beside them and in the open: the answer is
    that of the definition (the map's points in the cluster's box grown by the tolerance, each
    sampled cluster point's distance to the nearest of them, the principal direction of them)."""
    from lbdrake.perception.obstacle_detector import PriorStructure, _principal_axis

    rng = np.random.default_rng(3)
    wall_a = np.c_[rng.uniform(-10, 10, 4000), 0.02 * rng.standard_normal(4000), rng.uniform(0, 2, 4000)]
    wall_b = np.c_[5.0 + 0.02 * rng.standard_normal(3000), rng.uniform(0, 12, 3000), rng.uniform(0, 2, 3000)]
    prior = PriorStructure(np.concatenate([wall_a, wall_b]), 0.05)
    tol, fraction = 0.15, 0.8
    answers = set()
    for _ in range(60):
        c = rng.uniform([-9, -1], [9, 11])
        if rng.random() < 0.5:  # onto a wall
            c = (c[0], 0.0) if rng.random() < 0.5 else (5.0, c[1])
        xy = np.asarray(c) + rng.normal(0, [0.3, 0.06], (int(rng.integers(5, 400)), 2))
        lo, hi = xy.min(axis=0) - tol, xy.max(axis=0) + tol
        near = prior.xy[np.all((prior.xy >= lo) & (prior.xy <= hi), axis=1)]
        sample = xy[np.linspace(0, len(xy) - 1, 200).astype(int)] if len(xy) > 200 else xy
        expected = None
        if len(near) >= 2:
            d = np.linalg.norm(sample[:, None, :] - near[None, :, :], axis=2).min(axis=1)
            if np.mean(d <= tol) >= fraction:
                expected = _principal_axis(near)[0]
        got = prior.direction_on(xy, tol, fraction)
        assert got == expected
        answers.add(got is None)
    assert answers == {True, False}  # both kinds of answer were asked for


def test_each_structure_cell_is_its_own_points_box_centroid_and_principal_line():
    """The cells of a wall, computed for all cells at once, against each cell's own points by hand:
    the box, centroid, top and bottom, and the line through its ground points (direction of the
    largest spread, RMS distance across it); a cell of stereo points alone is an object."""
    from lbdrake.perception.obstacle_detector import _structure_cells

    config = ObstacleDetectorConfig()
    rng = np.random.default_rng(5)
    # An L of two noisy wall faces 12 m and 6 m long, 0-1.5 m high, and a few stereo points.
    a = np.c_[rng.uniform(-6, 6, 3000), 2.0 + 0.01 * rng.standard_normal(3000), rng.uniform(0, 1.5, 3000)]
    b = np.c_[6.0 + 0.01 * rng.standard_normal(1500), rng.uniform(-4, 2, 1500), rng.uniform(0, 1.5, 1500)]
    pw = np.concatenate([a, b, [[0.3, -3.2, 0.5], [0.4, -3.3, 0.6], [0.35, -3.25, 0.7]]])
    lidar = np.r_[np.ones(4500, bool), np.zeros(3, bool)]
    face = np.r_[np.zeros(3000), np.ones(1500), np.full(3, 2)]
    cells = _structure_cells(pw, lidar, 16, config)
    keys = {tuple(np.floor(xy[0] / config.structure_cell_m).astype(int)) for _, xy in cells}
    assert len(keys) == len(cells) > 15
    for cluster, xy in cells:
        k = np.floor(xy[0] / config.structure_cell_m)
        mine = np.all(np.floor(pw[:, :2] / config.structure_cell_m) == k, axis=1)
        q = pw[mine]
        assert np.array_equal(np.sort(xy, axis=0), np.sort(q[:, :2], axis=0))  # exactly its own points
        if not lidar[mine].any():
            assert not cluster.structure  # the stereo points: an object
            continue
        assert cluster.structure and cluster.points == len(q)
        lo, hi = q[:, :2].min(axis=0), q[:, :2].max(axis=0)
        assert cluster.p_W == pytest.approx(tuple((lo + hi) / 2), abs=1e-12)
        assert cluster.half_extents == pytest.approx(tuple(np.maximum((hi - lo) / 2, 0.05)), abs=1e-12)
        assert cluster.centroid_W == pytest.approx(tuple(q.mean(axis=0)), abs=1e-12)
        assert (cluster.height_m, cluster.z_min) == pytest.approx((q[:, 2].max(), q[:, 2].min()), abs=1e-12)
        d = q[:, :2] - q[:, :2].mean(axis=0)
        w, V = np.linalg.eigh(d.T @ d / len(d))
        assert abs(np.dot(cluster.line_dir, V[:, 1])) == pytest.approx(1.0, abs=1e-9)
        assert cluster.line_rms_m == pytest.approx(math.sqrt(w[0]), rel=1e-9)
        # A cell of one straight face: its line runs along the face, at the noise's RMS across it.
        if len(q) > 50 and len(np.unique(face[mine])) == 1:
            along = (1.0, 0.0) if face[mine][0] == 0 else (0.0, 1.0)
            assert abs(np.dot(cluster.line_dir, along)) > 0.99 and cluster.line_rms_m < 0.02


def test_a_track_gets_its_velocity_only_once_confirmed():
    # A box moving at v along x (the same scan translated by v t, a rigid move of every point),
    # scans every 0.1 s: reported from the first scan under one id, but with velocity unknown (and
    # zero) until it has confirm_hits associated detections; then it converges on v.
    confirm, v, dt = 3, 1.0, 0.1
    config = ObstacleDetectorConfig(
        processing_latency_s=0.0, tracker=dc.replace(ObstacleDetectorConfig().tracker, confirm_hits=confirm)
    )
    scan0, X_BS = _scan_of(BOX)
    detector = ctx = None
    ids = set()
    for k in range(12):
        xyz = scan0.xyz + np.float32([v * k * dt, 0.0, 0.0])
        scan = dc.replace(scan0, stamp=k * dt - scan0.period_s, xyz=xyz)
        obstacles, detector, ctx = _detect(config, scan, X_BS, t=k * dt, detector=detector, ctx=ctx)
        (ob,) = obstacles
        ids.add(ob.id)
        assert math.dist(ob.p_W, (4.0 + v * k * dt, 1.0)) < 0.1
        if k + 1 < confirm:
            assert not ob.velocity_known and ob.v_W == (0.0, 0.0), f"scan {k}"
        else:
            assert ob.velocity_known, f"scan {k}"
    assert len(ids) == 1
    assert ob.v_W == pytest.approx((v, 0.0), abs=0.1 * v)


def test_confirm_hits_counts_associated_detections():
    # The number is the tracker's: confirm_hits = 1 gives a velocity (zero, not yet observed) at
    # once; 5 holds it back for four scans.
    scan0, X_BS = _scan_of(BOX)
    for confirm in (1, 5):
        config = ObstacleDetectorConfig(processing_latency_s=0.0, tracker=TrackerConfig(confirm_hits=confirm))
        detector = ctx = None
        known = []
        for k in range(6):
            scan = dc.replace(scan0, stamp=k * 0.1 - scan0.period_s)
            (ob,), detector, ctx = _detect(config, scan, X_BS, t=k * 0.1, detector=detector, ctx=ctx)
            known.append(ob.velocity_known)
        assert known == [k + 1 >= confirm for k in range(6)]


@pytest.mark.parametrize("yaw_deg", [20.0, 35.0, 60.0])
def test_l_shape_yaw_of_a_rotated_box_is_its_rotation(yaw_deg):
    # A 1.2 x 0.6 m box turned by yaw about z, placed so that the lidar sees two of its faces at
    # 45 deg (its bearing from the lidar is yaw + 45 deg): the footprint's long axis is the box's x
    # axis, so the reported yaw equals the rotation modulo 180 deg, its half extents the box's.
    yaw = math.radians(yaw_deg)
    bearing = yaw + math.radians(45.0)
    centre = 4.0 * np.array([math.cos(bearing), math.sin(bearing)])
    box = [("box", Box(1.2, 0.6, 1.2), RigidTransform(RotationMatrix.MakeZRotation(yaw), [*centre, 0.6]))]
    scan, X_BS = _scan_of(box)
    (ob,), _, _ = _detect(ObstacleDetectorConfig(processing_latency_s=0.0), scan, X_BS)
    err = (ob.yaw - yaw + math.pi / 2) % math.pi - math.pi / 2
    assert abs(math.degrees(err)) < 1.0  # the fit searches yaw on a 0.5 deg grid
    assert ob.half_extents == pytest.approx((0.6, 0.3), abs=0.05)
    assert math.dist(ob.p_W, centre) < 0.05


# --- The latency pipeline: every scan through, at its capture time + the latency -------------


def _tick_run(config, rate_hz, n_scans, checks):
    """A detector ticking at rate_hz (a Simulator) whose input holds, from just after tick k - 1
    through tick k, the box scan re-stamped to end (be captured) at tick k. Returns the outputs
    at the times ``checks`` and the final queue stats."""
    period = 1.0 / rate_hz
    scan0, X_BS = _scan_of(BOX)
    detector = ObstacleDetector(config, X_BS, rate_hz=rate_hz)
    sim = Simulator(detector)
    ctx = sim.get_mutable_context()
    detector.GetInputPort("ego_state").FixValue(ctx, np.zeros(6))
    fix_scan = lambda k: detector.GetInputPort("scan").FixValue(
        ctx, AbstractValue.Make(dc.replace(scan0, stamp=k * period - scan0.period_s))
    )
    fix_scan(0)
    sim.Initialize()
    events = sorted([((k - 1) * period + 1e-7, 0, k) for k in range(1, n_scans)] + [(t, 1, t) for t in checks])
    out = {}
    for t, is_check, value in events:
        sim.AdvanceTo(t)
        if is_check:
            out[value] = list(detector.GetOutputPort("obstacles").Eval(ctx))
        else:
            fix_scan(value)
    stats = QueueStats(detector.GetOutputPort("queue_stats").Eval(ctx))
    return out, stats


@pytest.mark.parametrize("rate_hz", [5.0, 10.0, 20.0])
@pytest.mark.parametrize("latency_periods", [0.5, 2.5])  # latency below and above the period
def test_every_scan_is_released_at_its_capture_time_plus_the_latency(rate_hz, latency_periods):
    # Scan k is captured (ends) at tick k and taken up at that tick; its obstacles must be on the
    # output from capture + latency on, and the scan before's until a moment earlier. At 20 Hz a
    # 0.125 s latency is longer than the period: one pending slot would never deliver anything.
    period, n = 1.0 / rate_hz, 8
    latency = latency_periods * period
    config = ObstacleDetectorConfig(processing_latency_s=latency)
    release = [k * period + latency for k in range(n)]
    checks = [t - 1e-6 for t in release] + release
    out, stats = _tick_run(config, rate_hz, n, checks)
    for k, t in enumerate(release):
        assert len(out[t]) == 1, f"scan {k}: {len(out[t])} obstacles on the output at its release {t:.3f} s"
        (ob,) = out[t]
        assert ob.stamp == pytest.approx(k * period), f"scan {k} at its release {t:.3f} s"
        assert math.dist(ob.p_W, (4.0, 1.0)) < 0.05
        before = [o.stamp for o in out[t - 1e-6]]
        assert before == ([] if k == 0 else [pytest.approx((k - 1) * period)]), f"scan {k} early"
    # In order, none dropped; all released by the last check.
    assert (stats.dropped, stats.released, stats.pending) == (0, n, 0)


def test_a_detector_queue_of_one_drops_the_scans_that_find_it_busy_and_counts_them():
    # 20 Hz, latency two periods, at most one scan in processing: a scan is taken only once the
    # one before is released, every ceil(latency / period) = 2nd; the others are dropped.
    rate_hz, n = 20.0, 8
    period = 1.0 / rate_hz
    latency = 2 * period
    config = ObstacleDetectorConfig(processing_latency_s=latency, max_queue_length=1)
    taken = list(range(0, n, math.ceil(latency / period - 1e-9)))
    checks = [k * period + latency for k in range(n)]
    out, stats = _tick_run(config, rate_hz, n, checks)
    delivered = []
    for t in checks:
        assert len(out[t]) == 1, f"{len(out[t])} obstacles on the output at {t:.3f} s"
        (ob,) = out[t]
        if not delivered or delivered[-1] != ob.stamp:
            delivered.append(ob.stamp)
    assert delivered == pytest.approx([k * period for k in taken])
    assert stats.dropped == n - len(taken) and stats.released == len(taken)


# --- Placing a scan with the vehicle pose at its capture time --------------------------------


def test_a_wall_is_placed_where_it_is_while_the_rover_drives_at_speed():
    # The lidar drives at v towards a wall whose face is at x = 3.5, range noise off. Its first
    # scan is deskewed to its end (the capture time) with the true twist and taken up a period
    # later, at the detector's next tick (as in a diagram), with the vehicle's state then. Placed
    # with the pose of that tick, the face would come out v / f further away (0.25 m); placed with
    # the pose at the scan's end it is where it is, to the detector's own resolution, half a voxel.
    v, face = 2.5, 3.5
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    wall = [("wall", Box(0.2, 6.0, 1.5), RigidTransform([face + 0.1, 0.0, 0.75]))]
    sim, lidar, _ = lidar_rig(LidarConfig(mount=MOUNT, range_noise=False), wall, v=(v, 0, 0), ground=True)
    period = 1.0 / lidar.spec.rotation_rate_hz
    scan = first_scan(sim, lidar)
    t_tick = scan.stamp + scan.period_s + period
    state = np.array([v * t_tick, 0.0, 0.0, v, 0.0, 0.0])
    scan = deskew(scan, *sensor_twist(state, lidar.X_BS))
    assert v * period > 2 * config.voxel_size_m  # the error the test must see
    obstacles, _, _ = _detect(config, scan, lidar.X_BS, t=t_tick, state=state)
    cells = [o for o in obstacles if o.static]
    assert len(cells) >= 5
    for o in cells:
        assert abs(o.p_W[0] - face) <= config.voxel_size_m / 2, o


def test_body_pose_at_follows_a_circular_arc_back_in_time():
    # A vehicle on a circle of radius rho at speed v (yaw rate v / rho): its state at t, taken
    # back by dt with its twist, is its analytic pose at t - dt.
    rho, v, t, dt = 4.0, 2.0, 1.3, 0.15
    w = v / rho

    def on_circle(s):
        yaw = w * s
        return [rho * math.sin(yaw), rho * (1 - math.cos(yaw)), yaw, v * math.cos(yaw), v * math.sin(yaw), w]

    X = body_pose_at(on_circle(t), -dt)
    x, y, yaw = on_circle(t - dt)[:3]
    assert X.translation() == pytest.approx([x, y, 0.0], abs=1e-9)
    assert math.atan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0]) == pytest.approx(yaw, abs=1e-9)


# --- Static vs moving: walls seen at a grazing angle, a crossing box -------------------------

DRIVE_MOUNT = MountConfig(xyz=[0.0, 0.0, 0.586], rpy_deg=[0, 0, 0])  # the rover's lidar mount
AT_REST = ControllerConfig().at_rest_speed_mps


def _prior_points(sim) -> np.ndarray:
    """The prior map of a rig's static scene, as lbdrake samples it for localization."""
    sg = next(s for s in sim.get_system().GetSystems() if isinstance(s, SceneGraph))
    return build_prior_map(sg.model_inspector(), {}, PriorMapConfig(use_cache=False)).points


def _drive_past(shapes, v, seconds, config, with_prior):
    """A VLP-16 on the rover's mount driving at v along +x from the origin past static
    ``shapes``; every scan deskewed to its end with the true twist and handed to a detector at its
    capture time with the true state. Returns [(t, obstacles)] per scan."""
    sim, lidar, _ = lidar_rig(LidarConfig(mount=DRIVE_MOUNT), shapes, v=(v, 0, 0), ground=True)
    rate = lidar.spec.rotation_rate_hz
    detector = ObstacleDetector(
        config, lidar.X_BS, rate_hz=rate, prior_structure=_prior_points(sim) if with_prior else None
    )
    ctx = detector.CreateDefaultContext()
    lctx = lidar.GetMyContextFromRoot(sim.get_context())
    out = []
    for k in range(1, int(seconds * rate) + 1):
        sim.AdvanceTo((k + 0.75 / lidar.pattern.slices) / rate)
        scan = lidar.GetOutputPort("scan").Eval(lctx)
        t = scan.stamp + scan.period_s
        state = np.array([v * t, 0.0, 0.0, v, 0.0, 0.0])
        obstacles, _, _ = _detect(
            config,
            deskew(scan, *sensor_twist(state, lidar.X_BS)),
            lidar.X_BS,
            t=t,
            detector=detector,
            ctx=ctx,
            state=state,
        )
        out.append((t, obstacles))
    return out


def _moving(obstacles):
    return [o for o in obstacles if o.velocity_known and math.hypot(*o.v_W) > AT_REST]


def _describe(obstacles) -> str:
    return ", ".join(
        f"track at ({o.p_W[0]:.2f}, {o.p_W[1]:.2f}) moving at {math.hypot(*o.v_W):.2f} m/s" for o in obstacles
    )


# The rover 0.36 m beside a wall face (where it stopped at the parked-car corner), at 1.2 m/s.
# VLP-16 columns (0.2 deg apart) hit the wall r^2 dphi / d apart along it: beyond
# r = sqrt(eps d / dphi) = 5.6 m that exceeds the clustering eps (0.3 m), while a column's rings
# (2 deg apart) stay within eps of each other up to eps / 2 deg = 8.6 m: there the wall is a row of
# small separate clusters at fixed azimuths, which slide along it with the rover.
GRAZING_D, GRAZING_V = 0.36, 1.2


def test_a_wall_seen_at_a_grazing_angle_beside_its_near_cells_makes_no_moving_track():
    # The wall runs alongside from behind the rover: its near part is structure (cells) in every
    # scan, and the far columns lie on those cells' line.
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    wall = [("wall", Box(20.0, 0.3, 2.0), RigidTransform([9.0, GRAZING_D + 0.15, 1.0]))]
    runs = _drive_past(wall, GRAZING_V, 3.0, config, with_prior=False)
    fragments = [o for _, obs in runs for o in obs if not o.static and abs(o.p_W[1] - GRAZING_D) < 0.1]
    assert len(fragments) >= 10  # the sliding columns are there, as objects
    assert any(o.static for _, obs in runs for o in obs)
    for t, obs in runs:
        assert _moving(obs) == [], f"t = {t:.2f} s: {_describe(_moving(obs))}"


def test_a_wall_seen_only_at_a_grazing_angle_is_no_moving_track_with_the_prior_map():
    # The wall starts 6 m ahead: at first only its sliding columns and its end are seen, no cell
    # of it in the same scan; the prior map (sampled from the same scene) says it is structure.
    # Without the map the same scans do give moving tracks (what the map is for).
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    wall = [("wall", Box(20.0, 0.3, 2.0), RigidTransform([16.0, GRAZING_D + 0.15, 1.0]))]
    without = _drive_past(wall, GRAZING_V, 1.5, config, with_prior=False)
    assert not any(o.static for o in without[0][1])
    assert any(_moving(obs) for _, obs in without)
    for t, obs in _drive_past(wall, GRAZING_V, 1.5, config, with_prior=True):
        assert _moving(obs) == [], f"t = {t:.2f} s: {_describe(_moving(obs))}"


def test_a_box_crossing_in_front_of_a_wall_is_a_moving_track_with_its_speed_within_its_sigma():
    # A 0.5 m box crosses 4 m ahead at 1.5 m/s, parallel to a mapped wall 3 m behind it (scanned
    # afresh at each of its positions by a resting lidar): it is on no static surface, so it
    # becomes a moving track whose speed is within its own sigma of the truth.
    speed, period, y0 = 1.5, 0.1, 2.0
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    wall = ("wall", Box(0.3, 12.0, 2.0), RigidTransform([7.15, 0.0, 1.0]))
    prior = _prior_points(lidar_rig(LidarConfig(mount=DRIVE_MOUNT), [wall], ground=True)[0])
    detector = ctx = None
    for k in range(20):
        y = y0 - speed * k * period
        box = ("box", Box(0.5, 0.5, 1.0), RigidTransform([4.0, y, 0.5]))
        sim, lidar, _ = lidar_rig(LidarConfig(mount=DRIVE_MOUNT), [wall, box], ground=True)
        if detector is None:
            detector = ObstacleDetector(config, lidar.X_BS, rate_hz=1 / period, prior_structure=prior)
            ctx = detector.CreateDefaultContext()
        scan = dc.replace(first_scan(sim, lidar), stamp=k * period - period)
        obstacles, _, _ = _detect(config, scan, lidar.X_BS, t=k * period, detector=detector, ctx=ctx)
        (ob,) = [o for o in obstacles if not o.static]
        # Between its seen face (x = 3.75, less the face's range noise) and its far side.
        assert 3.75 - 0.1 <= ob.p_W[0] <= 4.25 and abs(ob.p_W[1] - y) < 0.3
    assert ob.velocity_known
    assert abs(math.hypot(*ob.v_W) - speed) <= ob.velocity_sigma
    assert ob.v_W[1] < 0 and abs(ob.v_W[0]) <= ob.velocity_sigma


# --- Structure on lidar evidence: stereo outliers do not make a passing object a wall --------


def _stereo_points(p_S: np.ndarray) -> LidarScan:
    """Stereo points in the lidar frame as LidarStereoFusion hands them on (ring >= offset)."""
    n = len(p_S)
    f32 = lambda a: np.asarray(a, np.float32)
    return LidarScan(
        sensor="stereo",
        stamp=0.0,
        xyz=f32(p_S),
        intensity=f32(np.ones(n)),
        ring=(STEREO_RING_OFFSET + np.arange(n) % 8).astype(np.uint16),
        time=f32(np.full(n, 0.1)),
        range=f32(np.linalg.norm(p_S, axis=1)),
    )


def _fused(lidar: LidarScan, stereo: LidarScan) -> LidarScan:
    cat = lambda a, b: np.concatenate([a, b])
    return dc.replace(
        lidar,
        xyz=cat(lidar.xyz, stereo.xyz),
        intensity=cat(lidar.intensity, stereo.intensity),
        ring=cat(lidar.ring.astype(np.uint16), stereo.ring),
        time=cat(lidar.time, stereo.time),
        range=cat(lidar.range, stereo.range),
    )


def _front_face_and_streak(x_face, half_width, height, mount_z, streak_m):
    """Stereo points every 5 cm on a face at x = x_face (sensor frame: z from the mount), plus an
    outlier streak: matches along the ray through the face's edge, every 0.2 m (closer than the
    clustering eps, so they chain to the object) out to ``streak_m`` behind it."""
    ys, zs = np.meshgrid(np.arange(-half_width, half_width + 1e-9, 0.05), np.arange(0.2, height - 0.05, 0.05))
    face = np.column_stack([np.full(ys.size, x_face), ys.ravel(), zs.ravel() - mount_z])
    edge = np.array([x_face, half_width, 1.0 - mount_z])
    ranges = np.linalg.norm(edge) + np.arange(0.2, streak_m + 1e-9, 0.2)
    streak = edge / np.linalg.norm(edge) * ranges[:, None]
    return np.vstack([face, streak]), len(streak)


def test_with_a_prior_map_a_car_is_one_tracked_object_and_a_mapped_wall_is_cells():
    # A 3.5 x 1.6 x 1.35 m car broadside 4 m ahead, a mapped 12 m wall 2 m behind it: with the map
    # the car (on no mapped surface, shorter than the largest vehicle) is one tracked object that
    # can be predicted to move, its full side seen; the wall is structure. Without a map the
    # 2 m rule makes the car wall cells (the price of no grazing-angle ghosts without a map).
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    car = ("car", Box(1.6, 3.5, 1.35), RigidTransform([4.8, 0.0, 0.675]))
    wall = ("wall", Box(0.2, 12.0, 2.0), RigidTransform([6.1, 0.0, 1.0]))
    scan, X_BS = _scan_of([car, wall], range_noise=False)
    ys = np.linspace(-6.0, 6.0, 241)
    mapped = np.column_stack([np.full_like(ys, 6.0), ys, np.full_like(ys, 1.0)])
    detector = ObstacleDetector(config, X_BS, rate_hz=10.0, prior_structure=mapped)
    obstacles, _, _ = _detect(config, scan, X_BS, detector=detector, ctx=detector.CreateDefaultContext())
    cars = [o for o in obstacles if abs(o.p_W[0] - 4.0) < 0.5]
    assert len(cars) == 1 and not cars[0].static
    assert 2 * max(cars[0].half_extents) == pytest.approx(3.5, abs=0.3)
    assert all(o.static for o in obstacles if o.p_W[0] > 5.5)
    assert any(o.p_W[0] > 5.5 for o in obstacles)
    no_map, _, _ = _detect(config, scan, X_BS)
    assert all(o.static for o in no_map if abs(o.p_W[0] - 4.0) < 0.5)


def test_a_tall_object_with_stereo_outliers_stays_one_object_and_a_wall_still_makes_cells():
    # A 0.5 x 0.3 x 1.7 m cart 1 m ahead, its stereo points chained by a 2.6 m outlier streak to
    # beyond the largest object: the lidar's points span 0.3 m, so it is one object, not walls, and
    # its footprint is the cart's (the streak is outside the bulk of its points).
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    cart = [("cart", Box(0.5, 0.3, 1.7), RigidTransform([1.25, 0.0, 0.85]))]
    lidar_scan, X_BS = _scan_of(cart)
    stereo, streak = _front_face_and_streak(1.0, 0.15, 1.7, MOUNT.xyz[2], config.max_cluster_extent_m + 0.6)
    assert streak <= 0.05 * (len(lidar_scan) + len(stereo))  # "a few" outliers
    assert math.dist(stereo[-1][:2], (1.25, 0.0)) > config.max_cluster_extent_m
    obstacles, _, _ = _detect(config, _fused(lidar_scan, _stereo_points(stereo)), X_BS)
    assert len(obstacles) == 1, f"{len(obstacles)} obstacles, {sum(o.static for o in obstacles)} of them static"
    (ob,) = obstacles
    assert not ob.static
    u = np.array([math.cos(ob.yaw), math.sin(ob.yaw)])
    w = np.array([-u[1], u[0]])
    for a in (-1, 1):
        for b in (-1, 1):  # every corner inside the cart's footprint, give or take a voxel
            x, y = np.asarray(ob.p_W) + a * ob.half_extents[0] * u + b * ob.half_extents[1] * w
            assert 1.0 - config.voxel_size_m <= x <= 1.5 + config.voxel_size_m
            assert abs(y) <= 0.15 + config.voxel_size_m
    # A 6 m wall, lidar and the same stereo points on its face, still becomes static cells.
    wall = [("wall", Box(0.2, 6.0, 1.5), RigidTransform([3.6, 0.0, 0.75]))]
    lidar_scan, _ = _scan_of(wall)
    stereo, _ = _front_face_and_streak(3.5, 3.0, 1.5, MOUNT.xyz[2], 0.0)
    obstacles, _, _ = _detect(config, _fused(lidar_scan, _stereo_points(stereo)), X_BS)
    assert obstacles and all(o.static for o in obstacles)
    assert math.floor(3.0 / config.structure_cell_m) * 2 <= len(obstacles)


def test_stereo_points_alone_never_make_structure():
    # The same 6 m face seen by the stereo camera only: an obstacle, but no static wall cells.
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    stereo, _ = _front_face_and_streak(3.5, 3.0, 1.5, MOUNT.xyz[2], 0.0)
    empty, X_BS = _scan_of([])
    obstacles, _, _ = _detect(config, _fused(empty, _stereo_points(stereo)), X_BS)
    assert obstacles and not any(o.static for o in obstacles)


def test_voxels_are_numpy_uniques_first_points_and_inverse():
    # Keys with few and many repeats, negative and large: each cell's first point is its
    # smallest index, cells in key order, and every point maps to its own cell.
    from lbdrake.perception.obstacle_detector import _voxels

    rng = np.random.default_rng(0)
    for n in (0, 1, 7, 5000):
        for spread in (1, 40, 10**12):
            keys = rng.integers(-spread, spread + 1, n).astype(np.int64)
            first, inv = _voxels(keys)
            _, first_np, inv_np = np.unique(keys, return_index=True, return_inverse=True)
            np.testing.assert_array_equal(first, first_np)
            np.testing.assert_array_equal(inv, inv_np.ravel())
            if n:
                assert np.all(keys[first][inv] == keys)
