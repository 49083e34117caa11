"""The pole camera's detector: grid homography, MLR correction, and locating the RC car in a
rendered image of the blind corner."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageRgba8U

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.errors import ScenarioError
from lbdrake.geometry.camera import project
from lbdrake.perception.camera_detector import (
    CameraCalibration,
    CameraDetector,
    CameraDetectorConfig,
    apply_mlr,
    fit_mlr,
    grid_homography,
    grounded,
    group_boxes,
    image_points,
    to_ground,
)
from lbdrake.perception.latency_queue import QueueStats
from lbdrake.scenario import InfrastructureCameraConfig, load_scenario
from lbdrake.sensors.infrastructure_camera import GRID_ORIGIN, GRID_POINTS, GRID_SIZE_M, camera_pose, intrinsics

FILE = SCENARIOS / "blind_corner.yaml"
FAST = ["ego.stereo.mode: fast"]


def test_homography_maps_the_7x7_calibration_grid_back_within_1_cm():
    cam = InfrastructureCameraConfig()
    X_WC = camera_pose(cam)
    # Grid corners found to 0.1 px (sub-pixel corner refinement), seed 003's 3 x 3 m grid.
    H, rms = grid_homography(X_WC, *intrinsics(cam), GRID_ORIGIN, GRID_SIZE_M, GRID_POINTS, pixel_noise_px=0.1, seed=3)
    assert rms < 0.01
    # And off the grid, on the approach lane 6 m out, the plane mapping still holds.
    p = np.array([[1.75, 6.0, 0.0]])
    assert np.linalg.norm(to_ground(H, project(p, X_WC, *intrinsics(cam)))[0] - p[0, :2]) < 0.05


def _box_of(X_WC, cam, footprint_xy, half, height):
    """The image bounding box (x, y, w, h) of an upright box standing on the ground."""
    cx, cy = footprint_xy
    corners = np.array([(cx + sx * half, cy + sy * half, z) for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, height)])
    uv = project(corners, X_WC, *intrinsics(cam))
    (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
    return (u0, v0, u1 - u0, v1 - v0)


def test_the_bottom_centre_maps_an_object_to_the_ground_whatever_its_height():
    # The box centre of a 1.7 m walker is 0.85 m up: the homography maps it along the camera's
    # ray to the ground far beyond the walker; the bottom centre is its nearest ground contact.
    cam = InfrastructureCameraConfig()
    X_WC = camera_pose(cam)
    H, _ = grid_homography(X_WC, *intrinsics(cam), GRID_ORIGIN, GRID_SIZE_M, GRID_POINTS)
    for foot in [(1.75, 4.0), (1.0, 1.0), (2.5, -1.0)]:
        boxes = [_box_of(X_WC, cam, foot, 0.15, h) for h in (0.15, 1.7)]
        low, tall = to_ground(H, image_points(boxes, "bottom_centre"))
        # The same ground point to within the footprint's half width (a taller box is wider in
        # the image, which moves its centre column sideways).
        assert np.linalg.norm(low - tall) < 0.15
        assert np.linalg.norm(low - foot) < 0.15 * math.sqrt(2) + 0.01  # within the footprint
        low_c, tall_c = to_ground(H, image_points(boxes, "box_centre"))
        # The camera is 2.5 m up: the tall one's centre lands at least a metre off.
        assert np.linalg.norm(tall_c - foot) > 1.0 > np.linalg.norm(low_c - foot)


def test_blobs_of_one_object_are_grouped_and_separate_objects_are_not():
    torso, feet = (100, 100, 40, 60), (110, 180, 20, 8)  # 20 px below: within 0.5 x 60 px
    far_car = (300, 120, 30, 15)
    assert group_boxes([torso, feet, far_car], 0.5) == [(100, 100, 40, 88), far_car]
    assert group_boxes([torso, feet, far_car], 0.0) == sorted([torso, feet, far_car])
    # Transitive: a chain of stacked parts is one object.
    assert group_boxes([(0, 0, 10, 10), (0, 12, 10, 10), (3, 24, 10, 10)], 0.25) == [(0, 0, 13, 34)]
    # A tall walker beside a low rover in the image: two objects, however close.
    assert group_boxes([(316, 246, 65, 187), (256, 236, 36, 33)], 0.5) == [(256, 236, 36, 33), (316, 246, 65, 187)]


def test_a_box_cut_off_by_the_lower_image_border_is_not_placed_on_the_ground():
    # 480 rows: a walker whose feet are below the image ends at row 479 (the border).
    assert grounded([(10, 300, 40, 179), (100, 300, 40, 170)], 480) == [(100, 300, 40, 170)]


def test_mlr_removes_a_synthetic_systematic_error():
    rng = np.random.default_rng(0)
    truth = rng.uniform([0.5, -2.0], [3.0, 6.0], (60, 2))
    # A box-centre bias that grows with distance from the camera, plus noise.
    raw = (
        truth
        + np.column_stack([0.04 + 0.03 * truth[:, 1], -0.1 + 0.05 * truth[:, 0]])
        + rng.normal(0, 0.005, truth.shape)
    )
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


def _synthetic_camera(latency_s, rate_hz):
    """A camera detector on 64 x 64 images of grey ground, calibrated so that pixel (u, v) is the
    ground point 0.05 (u, v) (homography diag(0.05, 0.05, 1), identity MLR)."""
    background = np.full((64, 64, 3), 90, np.uint8)
    cal = CameraCalibration(
        H=np.diag([0.05, 0.05, 1.0]),
        mlr=np.array([[0.0, 1, 0], [0, 0, 1]]),
        grid_residual_m=0.0,
        raw_error_m=0.0,
        corrected_error_m=0.0,
        background=background,
    )
    config = CameraDetectorConfig(processing_latency_s=latency_s)
    return CameraDetector(config, rate_hz, calibration=cal), config


def _frame(k):
    """Frame k: a red 6 x 6 px car at u = 10 + 3 k (0.15 m per frame), v = 30."""
    rgba = np.full((64, 64, 4), 255, np.uint8)
    rgba[..., :3] = 90
    rgba[30:36, 10 + 3 * k : 16 + 3 * k, :3] = (220, 20, 20)
    image = ImageRgba8U(64, 64)
    image.mutable_data[:] = rgba
    return image


@pytest.mark.parametrize("latency_periods", [0.0, 0.5, 2.5])
def test_camera_tracks_of_each_frame_are_released_at_its_capture_time_plus_the_latency(latency_periods):
    # 10 Hz frames, frame k captured at tick k. A track is reported from its second frame
    # (confirm_hits) on; frame k's tracks must be on the output from t_k + latency, the frame
    # before's until just then. Latency 0 (the default) is the detector as it was: a frame's
    # tracks on the output as soon as its tick has run.
    rate_hz, n = 10.0, 6
    period = 1.0 / rate_hz
    latency = latency_periods * period
    det, config = _synthetic_camera(latency, rate_hz)
    sim = Simulator(det)
    ctx = sim.get_mutable_context()
    det.GetInputPort("image").FixValue(ctx, _frame(0))
    sim.Initialize()
    eps = 1e-6  # an update at t takes effect as the simulator steps past t
    release = [k * period + latency + eps for k in range(n)]
    events = sorted(
        [((k - 1) * period + 2 * eps, 0, k) for k in range(1, n)]  # frame k on the input
        + [(t, 1, k) for k, t in enumerate(release)]  # at its release
        + [(t - 2 * eps, 2, k) for k, t in enumerate(release) if k]
    )  # just before it
    for t, kind, k in events:
        sim.AdvanceTo(max(t, 0.0))
        if kind == 0:
            det.GetInputPort("image").FixValue(ctx, _frame(k))
            continue
        tracks = list(det.GetOutputPort("tracks").Eval(ctx))
        frame = k if kind == 1 else k - 1  # at its release, or just before it
        if frame < config.tracker.confirm_hits - 1:
            assert tracks == [], f"frame {frame} reported at {t:.3f} s"
            continue
        (tr,) = tracks
        assert tr.stamp == pytest.approx(frame * period), f"at {t:.3f} s"
        assert tr.p_W[0] == pytest.approx(0.05 * (10 + 3 * frame + 3), abs=0.05)
    stats = QueueStats(det.GetOutputPort("queue_stats").Eval(ctx))
    assert stats.dropped == 0 and stats.released == n


def test_a_negative_camera_processing_latency_is_refused_naming_its_field():
    with pytest.raises(ScenarioError, match=r"infrastructure_camera.detector"):
        load_scenario(
            FILE, "condition_3", ["policy: connected", "infrastructure_camera.detector.processing_latency_s: -0.1"]
        )
