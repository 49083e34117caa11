"""The lidar obstacle detector through its ports: clustering and centroids, RANSAC ground removal,
delivery after the processing latency, walls split into static cells, track confirmation and the
L-shape yaw of a rotated box."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from lidar_scenes import first_scan, lidar_detector_rig, lidar_rig
from lbdrake.perception.obstacle_detector import ObstacleDetector, ObstacleDetectorConfig, structure_id
from lbdrake.perception.tracking import TrackerConfig
from lbdrake.sensors.lidar import LidarConfig, MountConfig

MOUNT = MountConfig(xyz=[0, 0, 0.8], rpy_deg=[0, 0, 0])


def _scan_of(shapes, **lidar):
    """The first scan of a resting lidar 0.8 m above the ground at the origin."""
    sim, lidar_sys, _ = lidar_rig(LidarConfig(mount=MOUNT, **lidar), shapes, ground=True)
    return first_scan(sim, lidar_sys), lidar_sys.X_BS


def _detect(config, scan, X_BS, t=0.0, detector=None, ctx=None):
    """One forced update of a detector (a new one unless given) at time t on ``scan``."""
    if detector is None:
        detector = ObstacleDetector(config, X_BS, rate_hz=10.0)
        ctx = detector.CreateDefaultContext()
    ctx.SetTime(t)
    detector.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(scan))
    detector.GetInputPort("ego_state").FixValue(ctx, [0, 0, 0, 0, 0, 0])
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


def test_in_a_diagram_a_scan_waits_for_the_next_detector_tick_then_the_latency():
    # The lidar publishes its first revolution (stamp 0, captured by 1/f) at the first slice of the
    # next one, half a slice period later; the detector, ticking at the lidar's rate from t = 0,
    # takes it up at its next tick and delivers it processing_latency_s after that tick.
    latency = 0.05
    sim, lidar, detector = lidar_detector_rig(LidarConfig(mount=MOUNT), BOX,
                                              ObstacleDetectorConfig(processing_latency_s=latency))
    period = 1.0 / lidar.spec.rotation_rate_hz
    published = period + 0.5 * period / lidar.pattern.slices
    tick = math.ceil(published / period - 1e-9) * period
    ctx = sim.get_mutable_context()
    out = lambda: list(detector.GetOutputPort("obstacles").Eval(detector.GetMyContextFromRoot(ctx)))
    for t in (period + latency, tick, tick + latency - 1e-3):
        sim.AdvanceTo(t)
        assert out() == [], f"delivered at {t:.3f} s"
    sim.AdvanceTo(tick + latency)
    (ob,) = out()
    assert ob.stamp == pytest.approx(period)                   # the capture time: the scan's end
    assert math.dist(ob.p_W, (4.0, 1.0)) < 0.05


def test_a_wall_is_split_into_static_cells_no_longer_than_the_cell_size():
    # A 5.9 m wall face at x = 3.5: far longer than max_cluster_extent_m, so structure, one static
    # obstacle per occupied 1 m grid cell: y cells -3 .. 2, all in the x cell 3.
    config = ObstacleDetectorConfig(processing_latency_s=0.0)
    cell = config.structure_cell_m
    half_y = 2.95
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
        assert o.p_W[0] == pytest.approx(3.5, abs=0.05 + 1e-6)   # on the face (0.05: the extent floor)
        assert o.id == structure_id(o.p_W, cell) and o.yaw == 0.0
    # ... and the cells cover the face from end to end.
    y_lo = min(o.p_W[1] - o.half_extents[1] for o in obstacles)
    y_hi = max(o.p_W[1] + o.half_extents[1] for o in obstacles)
    assert y_lo == pytest.approx(-half_y, abs=0.05) and y_hi == pytest.approx(half_y, abs=0.05)
    assert len({o.id for o in obstacles}) == len(obstacles)


def test_a_track_gets_its_velocity_only_once_confirmed():
    # A box moving at v along x (the same scan translated by v t, a rigid move of every point),
    # scans every 0.1 s: reported from the first scan under one id, but with velocity unknown (and
    # zero) until it has confirm_hits associated detections; then it converges on v.
    confirm, v, dt = 3, 1.0, 0.1
    config = ObstacleDetectorConfig(processing_latency_s=0.0, tracker=dc.replace(
        ObstacleDetectorConfig().tracker, confirm_hits=confirm))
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
    assert abs(math.degrees(err)) < 1.0         # the fit searches yaw on a 0.5 deg grid
    assert ob.half_extents == pytest.approx((0.6, 0.3), abs=0.05)
    assert math.dist(ob.p_W, centre) < 0.05
