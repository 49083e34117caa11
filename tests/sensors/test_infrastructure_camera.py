"""The pole camera: its pose, the check that it sees the junction, and how far along the hidden
lane it sees (frustum, depth range, walls)."""

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.perception.occlusion_monitor import pole_camera_lane_coverage
from lbdrake.scenario import InfrastructureCameraConfig, ScenarioError, load_scenario
from lbdrake.sensors.infrastructure_camera import camera_pose, check_sees_junction

FILE = SCENARIOS / "blind_corner.yaml"


def test_camera_pose_looks_at_its_target_upright():
    cam = InfrastructureCameraConfig()
    R = camera_pose(cam).rotation().matrix()
    axis = np.subtract(cam.look_at, cam.position)
    np.testing.assert_allclose(R[:, 2], axis / np.linalg.norm(axis), atol=1e-12)    # z forward
    assert R[2, 0] == pytest.approx(0.0, abs=1e-12)                                  # x right: level
    assert R[2, 1] < 0                                                               # y down
    np.testing.assert_allclose(camera_pose(cam).translation(), cam.position)


def test_camera_that_does_not_see_the_junction_is_an_error_naming_the_field():
    with pytest.raises(ScenarioError, match="infrastructure_camera.*does not see the junction"):
        check_sees_junction(InfrastructureCameraConfig(look_at=[20.0, -20.0, 0.0]))
    with pytest.raises(ScenarioError, match="blind_corner.yaml: scenario 'condition_3'.*does not see the junction"):
        build(load_scenario(FILE, "condition_3", ["policy: connected",
                                                  "infrastructure_camera.look_at: [20.0, -20.0, 0.0]"]))


def _depth_cut(cam, lane, range_m, spacing_m=0.25):
    """By hand: the lane (straight, along +y from its conflict point) sampled every spacing_m;
    a phantom's centre at half its height has depth (p - camera) . optical axis, linear in the
    arc length y; the first sample whose depth exceeds range_m."""
    (x0, y0), (x1, y1) = lane.lane
    assert x0 == x1 and y1 > y0
    c = np.asarray(cam.position, float)
    a = np.subtract(cam.look_at, cam.position) / np.linalg.norm(np.subtract(cam.look_at, cam.position))
    depth_at_start = (x0 - c[0]) * a[0] + (y0 - c[1]) * a[1] + (lane.height_m / 2 - c[2]) * a[2]
    s_cut = (range_m - depth_at_start) / a[1]          # depth grows by a_y per metre along the lane
    return max(0.0, np.floor(s_cut / spacing_m + 1.0) * spacing_m)


def test_pole_camera_lane_coverage_is_cut_by_its_depth_range():
    # Written against the public names (they replace the private builder._pole_camera_lane_coverage
    # and built.perception._rc_camera).
    s = load_scenario(FILE, "condition_3", ["policy: connected_cautious", "perception_source: oracle",
                                            "localization: ground_truth"])
    built = build(s)
    raycaster = built.camera_raycaster
    lane = s.occlusion_approaches[0]
    coverage = pole_camera_lane_coverage(s.infrastructure_camera, s.occlusion_approaches, raycaster)
    assert list(coverage) == [pytest.approx(12.0)]       # sees the whole mapped lane
    # With an 8 m (10 m) depth range: the first lane sample whose depth along the optical axis
    # exceeds it. (8 m: depth = (54.19 + 6.65 y) / 8.49 m passes 8 m at y = 2.07 m: the 2.25 m sample.)
    for range_m in (8.0, 10.0):
        expected = _depth_cut(s.infrastructure_camera, lane, range_m)
        assert 0.5 < expected < 11.0
        s.infrastructure_camera.max_range_m = range_m
        coverage = pole_camera_lane_coverage(s.infrastructure_camera, s.occlusion_approaches, raycaster)
        assert list(coverage) == [pytest.approx(expected)]
