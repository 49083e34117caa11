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
    np.testing.assert_allclose(R[:, 2], axis / np.linalg.norm(axis), atol=1e-12)  # z forward
    assert R[2, 0] == pytest.approx(0.0, abs=1e-12)  # x right: level
    assert R[2, 1] < 0  # y down
    np.testing.assert_allclose(camera_pose(cam).translation(), cam.position)


def test_camera_that_does_not_see_the_junction_is_an_error_naming_the_field():
    with pytest.raises(ScenarioError, match="infrastructure_camera.*does not see the junction"):
        check_sees_junction(InfrastructureCameraConfig(look_at=[20.0, -20.0, 0.0]))
    with pytest.raises(ScenarioError, match="blind_corner.yaml: scenario 'condition_3'.*does not see the junction"):
        build(
            load_scenario(
                FILE, "condition_3", ["policy: connected", "infrastructure_camera.look_at: [20.0, -20.0, 0.0]"]
            )
        )


def _depth_cut(cam, lane, range_m, spacing_m=0.25):
    """By hand: the lane (straight, along +y from its conflict point) sampled every spacing_m;
    a phantom's centre at half its height has depth (p - camera) . optical axis, linear in the
    arc length y; the first sample whose depth exceeds range_m."""
    (x0, y0), (x1, y1) = lane.lane
    assert x0 == x1 and y1 > y0
    c = np.asarray(cam.position, float)
    a = np.subtract(cam.look_at, cam.position) / np.linalg.norm(np.subtract(cam.look_at, cam.position))
    depth_at_start = (x0 - c[0]) * a[0] + (y0 - c[1]) * a[1] + (lane.height_m / 2 - c[2]) * a[2]
    s_cut = (range_m - depth_at_start) / a[1]  # depth grows by a_y per metre along the lane
    return max(0.0, np.floor(s_cut / spacing_m + 1.0) * spacing_m)


def test_pole_camera_lane_coverage_is_cut_by_its_depth_range():
    # Written against the public names (they replace the private builder._pole_camera_lane_coverage
    # and built.perception._rc_camera).
    s = load_scenario(
        FILE, "condition_3", ["policy: connected_cautious", "perception_source: oracle", "localization: ground_truth"]
    )
    built = build(s)
    raycaster = built.camera_raycaster
    lane = s.occlusion_approaches[0]
    coverage = pole_camera_lane_coverage(s.infrastructure_camera, s.occlusion_approaches, raycaster)
    assert list(coverage) == [pytest.approx(12.0)]  # sees the whole mapped lane
    # With an 8 m (10 m) depth range: the first lane sample whose depth along the optical axis
    # exceeds it. (8 m: depth = (54.19 + 6.65 y) / 8.49 m passes 8 m at y = 2.07 m: the 2.25 m sample.)
    for range_m in (8.0, 10.0):
        expected = _depth_cut(s.infrastructure_camera, lane, range_m)
        assert 0.5 < expected < 11.0
        s.infrastructure_camera.max_range_m = range_m
        coverage = pole_camera_lane_coverage(s.infrastructure_camera, s.occlusion_approaches, raycaster)
        assert list(coverage) == [pytest.approx(expected)]


@pytest.fixture(scope="module")
def changed_region_build():
    b = build(
        load_scenario(
            FILE,
            "condition_3",
            ["policy: connected", "ego.stereo.mode: fast", "infrastructure_camera.render: changed_region"],
        )
    )
    ctx = b.diagram.CreateDefaultContext()
    b.set_initial_conditions(ctx)
    return b, ctx


def _image(cam, ctx):
    return cam.color_image_output_port().Eval(cam.GetMyContextFromRoot(ctx)).data.copy()


def test_changed_region_renders_cover_every_changed_pixel_and_detect_what_whole_renders_do(changed_region_build):
    # Fast mode's pole camera renders only where a moving body can be: every pixel in which a
    # whole render differs from the empty scene lies in that region, and the detector finds the
    # same objects at the same places in both images, along the RC car's whole lane.
    b, ctx = changed_region_build
    cam, det = b.diagram.GetSubsystemByName("pole_camera"), b.diagram.GetSubsystemByName("camera_detector")
    background = cam._background.copy()
    pc = b.plant.GetMyMutableContextFromRoot(ctx)
    agent = b.agents[0]
    seen = crops = 0
    placements = np.arange(-3.0, agent.path.length, 0.75)
    for k, s in enumerate(placements):
        agent.joint.set_pose(pc, list(agent.path.point_at(s)), agent.path.heading_at(s))
        fast = _image(cam, ctx)
        cam.set_background(None)
        whole = _image(cam, ctx)
        cam.set_background(background)
        changed = (whole != background).any(axis=2)
        region = cam.changed_region(cam.query_object_input_port().Eval(cam.GetMyContextFromRoot(ctx)))
        assert region is not None
        u0, v0, u1, v1 = region
        outside = changed.copy()
        outside[v0:v1, u0:u1] = False
        assert not outside.any(), (s, np.argwhere(outside)[:3])
        crops += (u1 - u0) * (v1 - v0) < 0.6 * changed.size  # a crop, not the frame
        # Seams: a crop is rasterised on its own, so a few edge pixels differ a little.
        assert (np.abs(fast.astype(int) - whole.astype(int)).max(axis=2) > 10).mean() < 1e-3
        xy_fast, xy_whole = det.locate(fast, frame=k), det.locate(whole, frame=k)
        assert len(xy_fast) == len(xy_whole)
        if len(xy_whole):
            seen += 1
            assert np.abs(np.sort(xy_fast, axis=0) - np.sort(xy_whole, axis=0)).max() < 0.01
    assert seen >= 5
    # The whole frame only where the car passes beside the camera, straddling its image plane.
    assert crops >= 0.8 * len(placements)


def test_changed_region_renders_nothing_when_no_body_moves_in_view(changed_region_build):
    b, ctx = changed_region_build
    cam = b.diagram.GetSubsystemByName("pole_camera")
    pc = b.plant.GetMyMutableContextFromRoot(ctx)
    for k, v in enumerate(b.world.vehicles):
        v.joint.set_pose(pc, [200.0 + 10 * k, 200.0], 0.0)
    assert cam.changed_region(cam.query_object_input_port().Eval(cam.GetMyContextFromRoot(ctx))) is None
    np.testing.assert_array_equal(_image(cam, ctx), cam._background)


def test_an_unknown_render_mode_is_an_error_naming_the_field():
    with pytest.raises(ScenarioError, match="blind_corner.yaml: scenario 'condition_3'.*infrastructure_camera.render"):
        load_scenario(FILE, "condition_3", ["policy: connected", "infrastructure_camera.render: crop"])


def test_every_drawn_body_not_welded_to_the_world_is_a_mover():
    # A wheel on a revolute joint moves with its own frame: it gets a box of its own; a body
    # welded to the world does not; a body with nothing drawn on it neither.
    from pydrake.geometry import Box, Cylinder, SceneGraph
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import RevoluteJoint, SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    from lbdrake.sensors.infrastructure_camera import mover_boxes

    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.001))
    sg = builder.AddSystem(SceneGraph())
    plant.RegisterAsSourceForSceneGraph(sg)
    M = SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1)
    wall, car, wheel, _ghost = (plant.AddRigidBody(n, M) for n in ("wall", "car", "wheel", "ghost"))
    plant.WeldFrames(plant.world_frame(), wall.body_frame())
    plant.AddJoint(RevoluteJoint("axle", car.body_frame(), wheel.body_frame(), [0, 1, 0]))
    for body, shape in ((wall, Box(4, 0.2, 2)), (car, Box(0.4, 0.2, 0.1)), (wheel, Cylinder(0.05, 0.02))):
        plant.RegisterVisualGeometry(body, RigidTransform(), shape, body.name(), [0.5, 0.5, 0.5, 1.0])
    plant.Finalize()
    boxes = {fid: c for fid, c in mover_boxes(plant, sg)}
    frames = {plant.GetBodyFrameIdOrThrow(b.index()): b.name() for b in (car, wheel)}
    assert set(boxes) == set(frames)
    hi = boxes[plant.GetBodyFrameIdOrThrow(car.index())].max(axis=0)
    assert np.all(hi >= [0.2, 0.1, 0.05]) and np.all(hi <= [0.2 + 0.011, 0.1 + 0.011, 0.05 + 0.011])  # padded
