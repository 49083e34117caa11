"""The pole camera's detector: grid homography, MLR correction, and locating the RC car in a
rendered image of the blind corner."""

import math

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.geometry.camera import project
from lbdrake.perception.camera_detector import apply_mlr, fit_mlr, grid_homography, to_ground
from lbdrake.scenario import InfrastructureCameraConfig, load_scenario
from lbdrake.sensors.infrastructure_camera import GRID_ORIGIN, GRID_POINTS, GRID_SIZE_M, camera_pose, intrinsics

FILE = SCENARIOS / "blind_corner.yaml"
FAST = ["ego.stereo.mode: fast"]


def test_homography_maps_the_7x7_calibration_grid_back_within_1_cm():
    cam = InfrastructureCameraConfig()
    X_WC = camera_pose(cam)
    # Grid corners found to 0.1 px (sub-pixel corner refinement), seed 003's 3 x 3 m grid.
    H, rms = grid_homography(X_WC, *intrinsics(cam), GRID_ORIGIN, GRID_SIZE_M, GRID_POINTS,
                             pixel_noise_px=0.1, seed=3)
    assert rms < 0.01
    # And off the grid, on the approach lane 6 m out, the plane mapping still holds.
    p = np.array([[1.75, 6.0, 0.0]])
    assert np.linalg.norm(to_ground(H, project(p, X_WC, *intrinsics(cam)))[0] - p[0, :2]) < 0.05


def test_mlr_removes_a_synthetic_systematic_error():
    rng = np.random.default_rng(0)
    truth = rng.uniform([0.5, -2.0], [3.0, 6.0], (60, 2))
    # A box-centre bias that grows with distance from the camera, plus noise.
    raw = truth + np.column_stack([0.04 + 0.03 * truth[:, 1], -0.1 + 0.05 * truth[:, 0]]) \
        + rng.normal(0, 0.005, truth.shape)
    A = fit_mlr(raw[::2], truth[::2])
    before = np.linalg.norm(raw[1::2] - truth[1::2], axis=1).mean()
    after = np.linalg.norm(apply_mlr(A, raw[1::2]) - truth[1::2], axis=1).mean()
    assert after < 0.1 * before


@pytest.fixture(scope="module")
def connected_build():
    return build(load_scenario(FILE, "condition_3", ["policy: connected"] + FAST))


def test_camera_detector_locates_the_rc_car_on_its_lane(connected_build):
    b = connected_build
    det = b.diagram.GetSubsystemByName("camera_detector")
    cam = b.diagram.GetSubsystemByName("pole_camera")
    ctx = b.diagram.CreateDefaultContext()
    pc = b.plant.GetMyMutableContextFromRoot(ctx)
    b.ego.joint.set_pose(pc, [-30.0, 0.0], 0.0)
    found = 0
    for k, y in enumerate([7.0, 4.0, 2.0, 0.0]):
        b.agents[0].joint.set_pose(pc, [1.75, y], -math.pi / 2)
        xy = det.locate(cam.color_image_output_port().Eval(cam.GetMyContextFromRoot(ctx)).data, frame=k)
        if len(xy):
            found += 1
            assert np.min(np.linalg.norm(xy - [1.75, y], axis=1)) < 0.15
    assert found >= 3
