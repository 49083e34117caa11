"""Scan-to-map registration (lbdrake/estimation/scan_matcher.py): ``register`` on a real scan of
the car park, and the ``ScanMatcher`` block through its ports."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.errors import ScenarioError
from lbdrake.estimation.scan_matcher import MatcherDiagnostics, ScanMatcher, ScanMatcherConfig, register
from lbdrake.scenario import load_scenario

GARAGE = SCENARIOS / "parking_garage.yaml"
# The known offset the matcher must undo: 0.3 m diagonally and 3 deg of yaw.
OFFSET = RigidTransform(RollPitchYaw(0, 0, math.radians(3.0)), [0.3 / math.sqrt(2), 0.3 / math.sqrt(2), 0])


@pytest.fixture(scope="module")
def garage_scan():
    """The rover at rest in the car park, its first full lidar scan, its true pose."""
    s = load_scenario(
        GARAGE,
        "garage_drive",
        [
            "ego.cruise_speed_mps: 0.0",
            "localization: ekf_passive",
            "ego.path: [[12.0, -2.0], [36.0, -2.0]]",
            "ego.start_s_m: 0.3",
        ],
    )
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    sim.AdvanceTo(0.11)
    lidar = built.lidars[0]
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    X_WB = built.plant.EvalBodyPoseInWorld(built.plant.GetMyContextFromRoot(ctx), built.ego.body)
    return s, built, lidar, scan, X_WB


@pytest.mark.parametrize("method", ["ndt_icp", "icp_plane", "gicp"])
def test_matcher_recovers_a_known_offset(garage_scan, method):
    s, built, lidar, scan, X_WB = garage_scan
    pts = scan.xyz.astype(float) @ lidar.X_BS.rotation().matrix().T + lidar.X_BS.translation()
    r = register(pts, built.localization.matcher.map_index, X_WB @ OFFSET, s.scan_matcher, method)
    err = X_WB.inverse() @ r.X_WB
    assert not r.rejected
    assert np.linalg.norm(err.translation()) < 0.01
    assert math.degrees(err.rotation().ToAngleAxis().angle()) < 0.1


def _matcher_context(matcher, scan, X_guess):
    ctx = matcher.CreateDefaultContext()
    matcher.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(scan))
    matcher.GetInputPort("guess").FixValue(ctx, [*X_guess.translation(), *RollPitchYaw(X_guess.rotation()).vector()])
    return ctx


def test_scan_matcher_block_outputs_the_match_its_covariance_and_counts(garage_scan):
    s, built, lidar, scan, X_WB = garage_scan
    matcher = built.localization.matcher
    ctx = _matcher_context(matcher, scan, X_WB @ OFFSET)
    assert matcher.GetOutputPort("measurement").Eval(ctx)[0] == -1.0  # nothing matched yet
    matcher.ExecuteForcedEvents(ctx)
    m = matcher.GetOutputPort("measurement").Eval(ctx)
    diag = MatcherDiagnostics(matcher.GetOutputPort("diagnostics").Eval(ctx))
    assert m[0] == pytest.approx(scan.stamp + scan.period_s)  # the pose at the scan's end
    assert m[1] == 1.0
    X_match = RigidTransform(RollPitchYaw(m[5:8]), m[2:5])
    assert np.linalg.norm((X_WB.inverse() @ X_match).translation()) < 0.01
    assert (diag.accepted_count, diag.rejected_count, diag.converged) == (1, 0, 1)
    assert s.scan_matcher.min_fitness <= diag.fitness <= 1.0 and diag.rmse_m >= 0 and diag.compute_ms > 0
    cov = matcher.GetOutputPort("covariance").Eval(ctx).reshape(6, 6)
    cfg = s.scan_matcher
    np.testing.assert_allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    assert np.all(np.diag(cov) >= np.array([cfg.min_sigma_m] * 3 + [cfg.min_sigma_rad] * 3) ** 2 * (1 - 1e-12))
    # The same scan again is not matched twice.
    matcher.ExecuteForcedEvents(ctx)
    again = MatcherDiagnostics(matcher.GetOutputPort("diagnostics").Eval(ctx))
    assert (again.accepted_count, again.rejected_count) == (1, 0)


def test_a_match_that_jumps_beyond_the_gate_is_rejected_and_counted(garage_scan):
    """With a 0.1 m jump gate, the correct match 0.3 m away from the guess is a jump: rejected."""
    s, built, lidar, scan, X_WB = garage_scan
    cfg = ScanMatcherConfig(max_translation_jump_m=0.1)
    matcher = ScanMatcher(cfg, built.localization.prior_map, lidar.X_BS, period_s=0.1, offset_s=0.0)
    ctx = _matcher_context(matcher, scan, X_WB @ OFFSET)
    matcher.ExecuteForcedEvents(ctx)
    assert matcher.GetOutputPort("measurement").Eval(ctx)[1] == 0.0
    diag = MatcherDiagnostics(matcher.GetOutputPort("diagnostics").Eval(ctx))
    assert (diag.accepted_count, diag.rejected_count) == (0, 1)
    direct = register(
        scan.xyz.astype(float) @ lidar.X_BS.rotation().matrix().T + lidar.X_BS.translation(),
        matcher.map_index,
        X_WB @ OFFSET,
        cfg,
    )
    assert direct.rejected and direct.reason.startswith("jump")


def test_bad_matcher_method_names_the_field():
    with pytest.raises(ScenarioError, match=r"scan_matcher\.method"):
        load_scenario(GARAGE, "garage_drive", ["scan_matcher.method: bogus"])


def test_after_an_accepted_match_the_next_scan_is_tracked_without_ndt(garage_scan, monkeypatch):
    # Tracking (KISS-ICP, Autoware): the scan after an accepted one starts at the tight ICP pass
    # from the EKF's guess; the first scan, and a scan after a rejection, run NDT first. The
    # tracked match is as accurate as the coarse-to-fine one.
    import dataclasses as dc

    from lbdrake.estimation import scan_matcher as sm

    s, built, lidar, scan, X_WB = garage_scan
    ndt_calls = []
    ndt = sm.o3d.pipelines.registration.registration_ndt
    monkeypatch.setattr(sm.o3d.pipelines.registration, "registration_ndt", lambda *a: (ndt_calls.append(1), ndt(*a))[1])
    matcher = ScanMatcher(s.scan_matcher, built.localization.prior_map, lidar.X_BS, period_s=0.1, offset_s=0.0)
    near = RigidTransform(RollPitchYaw(0, 0, 1e-3), [0.004, -0.003, 0.0])
    ctx = _matcher_context(matcher, scan, X_WB @ near)
    matcher.ExecuteForcedEvents(ctx)  # first scan: coarse to fine
    assert len(ndt_calls) == len(s.scan_matcher.ndt_resolutions_m)
    first = matcher.GetOutputPort("measurement").Eval(ctx).copy()
    assert first[1] == 1.0
    # The next scan, one period later, from the same place.
    nxt = dc.replace(scan, stamp=scan.stamp + scan.period_s)
    matcher.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(nxt))
    matcher.ExecuteForcedEvents(ctx)
    assert len(ndt_calls) == len(s.scan_matcher.ndt_resolutions_m)  # tracked: no NDT
    m = matcher.GetOutputPort("measurement").Eval(ctx)
    assert m[1] == 1.0
    X_first, X_tracked = (RigidTransform(RollPitchYaw(v[5:8]), v[2:5]) for v in (first, m))
    assert np.linalg.norm((X_WB.inverse() @ X_tracked).translation()) < 0.01
    assert np.linalg.norm((X_first.inverse() @ X_tracked).translation()) < 0.005
    # Long after the last match (a dropout): NDT again.
    late = dc.replace(scan, stamp=scan.stamp + 2.0)
    matcher.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(late))
    matcher.ExecuteForcedEvents(ctx)
    assert len(ndt_calls) == 2 * len(s.scan_matcher.ndt_resolutions_m)


def test_the_kept_tree_correspondences_are_open3ds():
    # Correspondences searched on the k-d tree kept per map crop: the same pairs as Open3D's
    # evaluate_registration (nearest map point within the distance).
    import open3d as o3d

    from lbdrake.estimation.scan_matcher import MapIndex
    from lbdrake.mapping.prior_map import PriorMap

    rng = np.random.default_rng(0)
    pts = rng.uniform(-10, 10, (5000, 3))
    m = MapIndex(PriorMap(points=pts, normals=np.tile([0.0, 0.0, 1.0], (5000, 1)), key="test"))
    tgt = m.crop([0.0, 0.0], 30.0)
    q = pts[:300] + rng.normal(0, 0.3, (300, 3))
    mine = m.correspondences(tgt, q, 0.5)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q))
    theirs = np.asarray(o3d.pipelines.registration.evaluate_registration(src, tgt, 0.5, np.eye(4)).correspondence_set)
    assert len(mine) > 100 and np.array_equal(mine, theirs[np.argsort(theirs[:, 0])])


@pytest.mark.parametrize("max_distance", [0.3, 1.0])
def test_kept_tree_point_to_plane_icp_is_open3ds(garage_scan, max_distance):
    # MapIndex.point_to_plane_icp runs Open3D's point-to-plane registration_icp (same step, same
    # stop) on the crop's kept k-d tree: the same transformation, fitness and inlier RMSE on a
    # real scan from a guess 5 cm and 1 deg off.
    import open3d as o3d

    s, built, lidar, scan, X_WB = garage_scan
    cfg, m = s.scan_matcher, built.localization.matcher.map_index
    pts = scan.xyz.astype(float) @ lidar.X_BS.rotation().matrix().T + lidar.X_BS.translation()
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(cfg.voxel_size_m)
    init = (X_WB @ RigidTransform(RollPitchYaw(0, 0, math.radians(1.0)), [0.04, -0.03, 0.0])).GetAsMatrix4()
    tgt = m.crop(init[:2, 3], cfg.crop_radius_m)
    reg = o3d.pipelines.registration
    theirs = reg.registration_icp(
        src,
        tgt,
        max_distance,
        init,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=cfg.max_iterations),
    )
    T, fitness, rmse, corr = m.point_to_plane_icp(tgt, np.asarray(src.points), init, max_distance, cfg.max_iterations)
    assert np.allclose(T, theirs.transformation, atol=1e-9)
    assert fitness == pytest.approx(theirs.fitness, abs=1e-12) and rmse == pytest.approx(theirs.inlier_rmse, rel=1e-9)
    assert len(corr) == len(theirs.correspondence_set)
    assert np.linalg.norm(T[:3, 3] - X_WB.translation()) < 0.01


def test_a_map_too_sparse_to_register_against_is_a_rejected_match_not_a_crash():
    # NDT needs cells with several map points; a map of isolated points gives Open3D nothing
    # to register against, and it raises: the matcher rejects the scan with the reason.
    from lbdrake.estimation.scan_matcher import MapIndex
    from lbdrake.mapping.prior_map import PriorMap

    rng = np.random.default_rng(1)
    grid = np.stack(np.meshgrid(np.arange(-20, 21, 5.0), np.arange(-20, 21, 5.0), [0.0]), -1).reshape(-1, 3)
    m = MapIndex(PriorMap(points=grid, normals=np.tile([0.0, 0.0, 1.0], (len(grid), 1)), key="sparse"))
    scan = rng.uniform(-10, 10, (500, 3))
    r = register(scan, m, RigidTransform(), ScanMatcherConfig(method="ndt"))
    assert r.rejected and r.reason.startswith("registration failed: No target NDT voxels"), r.reason
