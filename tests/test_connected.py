"""The connected chain of seed 003: pole camera (homography, MLR, detection), tracking, the V2I
link, and one short closed-loop run per policy, all on sensor perception and the EKF."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from conftest import DIAGRAMS
from lbdrake.builder import build
from lbdrake.comms.v2i_link import V2iConfig, V2iLink
from lbdrake.perception import tracking
from lbdrake.perception.camera_detector import apply_mlr, fit_mlr, grid_homography, project, to_ground
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.scenario import InfrastructureCameraConfig, ScenarioError, load_scenario
from lbdrake.sensors.infrastructure_camera import (GRID_ORIGIN, GRID_POINTS, GRID_SIZE_M, camera_pose,
                                                   check_sees_junction, intrinsics)
from lbdrake.sim.runner import simulate

FILE = DIAGRAMS / "blind_corner.yaml"
FAST = ["ego.stereo.mode: fast"]


# -- pole camera ---------------------------------------------------------------------------------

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


def test_camera_that_does_not_see_the_junction_is_an_error_naming_the_field():
    with pytest.raises(ScenarioError, match="infrastructure_camera.*does not see the junction"):
        check_sees_junction(InfrastructureCameraConfig(look_at=[20.0, -20.0, 0.0]))
    with pytest.raises(ScenarioError, match="blind_corner.yaml: scenario 'condition_3'.*does not see the junction"):
        build(load_scenario(FILE, "condition_3", ["policy: connected",
                                                  "infrastructure_camera.look_at: [20.0, -20.0, 0.0]"]))


@pytest.fixture(scope="module")
def connected_build():
    return build(load_scenario(FILE, "condition_3", ["policy: connected"] + FAST))


def test_rendered_calibration_reduces_the_rc_car_position_error(connected_build):
    cal = connected_build.diagram.GetSubsystemByName("camera_detector").calibration
    assert cal.grid_residual_m < 0.01
    assert cal.samples >= 20
    # Seed 003 §3.4.1 reports about 76 %; held-out placements, measured on our renders.
    assert cal.error_reduction > 0.6
    assert cal.corrected_error_m < 0.06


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


# -- tracking ------------------------------------------------------------------------------------

class _Det:
    def __init__(self, p):
        self.p_W, self.half_extents, self.yaw = p, (0.25, 0.12), 0.0


def test_tracker_keeps_one_identity_through_a_half_second_gap():
    cfg = tracking.TrackerConfig(measurement_sigma_m=0.05, gate_m=1.5, max_coast_s=1.0)
    state = tracking.TrackerState()
    rng = np.random.default_rng(1)
    ids = set()
    for k in range(90):                          # 3 s at 30 Hz, 3 m/s down the lane
        t = k / 30
        gap = 1.0 <= t < 1.5
        dets = [] if gap else [_Det((1.75 + rng.normal(0, 0.03), 6.0 - 3.0 * t + rng.normal(0, 0.03)))]
        state = tracking.step(state, dets, t, cfg)
        ids.update(tr.id for tr in state.tracks)
    assert ids == {0}
    (tr,) = state.tracks
    assert tr.x[3] == pytest.approx(-3.0, abs=0.2)


# -- V2I link ------------------------------------------------------------------------------------

class _FreshTracks(LeafSystem):
    """One camera track, captured now."""

    def __init__(self):
        super().__init__()
        self.DeclareAbstractOutputPort("tracks", lambda: AbstractValue.Make(ObstacleList()), self._calc)

    def _calc(self, context, output):
        output.set_value(ObstacleList((Obstacle(id=1, name="", source="camera", stamp=context.get_time(),
                                                p_W=(0, 0), yaw=0.0, half_extents=(0.2, 0.1)),)))


def _link(config, t_end, seed=0):
    builder = DiagramBuilder()
    link = builder.AddSystem(V2iLink(config, seed))
    src = builder.AddSystem(_FreshTracks())
    builder.Connect(src.get_output_port(), link.GetInputPort("tracks"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    stats = []

    def watch(root):
        stats.append((root.get_time(), *link.GetOutputPort("stats").Eval(link.GetMyContextFromRoot(root))))
        return EventStatus.Succeeded()
    sim.set_monitor(watch)
    sim.AdvanceTo(t_end)
    return np.array(stats)


def test_link_delays_messages_by_its_latency():
    s = _link(V2iConfig(rate_hz=10, latency_s=0.3), 2.0)
    # Capture stamps are the send times (no capture stamp newer than now): age is latency .. +1/rate.
    t, age = s[:, 0], s[:, 5]
    settled = t > 0.5
    assert age[settled].min() >= 0.3 - 1e-6 and age[settled].max() <= 0.3 + 0.1 + 0.006
    assert np.isinf(age[t < 0.29]).all()            # nothing has arrived yet


def test_link_loses_the_configured_fraction_independent_and_in_bursts():
    s = _link(V2iConfig(rate_hz=50, latency_s=0.0, loss=0.3), 40.0)
    sent, lost = s[-1, 1], s[-1, 3]
    assert lost / sent == pytest.approx(0.3, abs=0.03)
    # Gilbert-Elliott: bursts of mean length 1 / burst_leave, lost at 100 %.
    s = _link(V2iConfig(rate_hz=50, latency_s=0.0, burst_enter=0.05, burst_leave=0.25), 40.0)
    sent, lost = s[-1, 1], s[-1, 3]
    p_bad = 0.05 / (0.05 + 0.25)
    assert lost / sent == pytest.approx(p_bad, abs=0.05)
    # Longest stretch without data is far longer than independent loss of the same rate gives.
    age = s[:, 5]
    assert age[np.isfinite(age)].max() > 0.2


def test_jitter_reorders_messages_and_old_ones_are_ignored():
    s = _link(V2iConfig(rate_hz=20, latency_s=0.05, jitter_s=0.2), 10.0)
    stale = s[-1, 4]
    assert stale > 10                                # overtaken messages arrived and were dropped
    age = s[:, 5]
    t = s[:, 0]
    capture = (t - age)[np.isfinite(age)]
    assert np.all(np.diff(capture) >= -1e-9)         # the received data never goes back in time


@pytest.mark.parametrize("override,field", [
    ("v2i.latency_s: -0.1", "v2i.latency_s"), ("v2i.loss: 1.5", "v2i.loss"),
    ("v2i.burst_enter: -0.2", "v2i.burst_enter"), ("policy: reckless", "policy")])
def test_bad_link_and_policy_values_name_the_field(override, field):
    with pytest.raises(ScenarioError, match=f"blind_corner.yaml: scenario 'condition_3'.*{field}"):
        load_scenario(FILE, "condition_3", [override])


# -- one short closed-loop run per policy, condition 3 (seed 003's collision case) -------------------

def _run(policy, duration=3.0, *extra):
    return simulate(load_scenario(FILE, "condition_3", [f"policy: {policy}", f"simulation.duration_s: {duration}"]
                                  + FAST + list(extra)), name="condition_3").outcome


def test_policy_onboard_collides():
    o = _run("onboard", 3.0)
    assert o.perception_source == "sensors" and o.localization == "ekf"
    assert o.collision and o.collision_with == "rc_car"


def test_policy_onboard_cautious_stops_short_of_the_hidden_lane():
    o = _run("onboard_cautious", 3.0)
    assert not o.collision
    assert o.slow_onset_s is not None and o.slow_onset_s < 1.5
    assert o.min_gap_m > 0.1


def test_policy_connected_brakes_for_the_camera_track():
    o = _run("connected", 3.0)
    assert not o.collision and o.stopped and o.brake_cause == "rc_car"
    assert o.v2i_delivered > 0 and o.v2i_lost == 0
    # Camera frame + V2I latency + one control period, then the rover brakes.
    assert o.response_time_s < 1 / 30 + 0.1 + 0.1 + 0.05


def test_policy_connected_cautious_survives_a_lossy_link():
    o = _run("connected_cautious", 3.0, "v2i.loss: 0.5", "v2i.latency_s: 0.3")
    assert not o.collision
    assert o.v2i_lost > 0


def test_pole_camera_lane_coverage_is_cut_by_its_depth_range():
    from lbdrake.builder import _pole_camera_lane_coverage
    s = load_scenario(FILE, "condition_3", ["policy: connected_cautious", "perception_source: oracle",
                                            "localization: ground_truth"])
    built = build(s)
    rc = built.perception._rc_camera
    lane = s.occlusion_approaches[0]
    assert _pole_camera_lane_coverage(s, rc) == [pytest.approx(12.0)]    # sees the whole mapped lane
    # With a 8 m depth range: the first lane sample whose depth along the optical axis exceeds it.
    s.infrastructure_camera.max_range_m = 8.0
    X_WC = camera_pose(s.infrastructure_camera)
    samples = np.arange(0.0, 12.0 + 1e-9, 0.25)
    p = np.column_stack([np.full(len(samples), lane.lane[0][0]), samples, np.full(len(samples), lane.height_m / 2)])
    depth = (p - X_WC.translation()) @ X_WC.rotation().matrix()[:, 2]
    expected = samples[np.argmax(depth > 8.0)]
    assert 0.5 < expected < 11.0
    assert _pole_camera_lane_coverage(s, rc) == [pytest.approx(expected)]


def test_policy_connected_cautious_gets_through_on_half_second_old_v2i():
    # Every message is older than v2i_fresh_s: the camera's stretch of the lane, less what a phantom
    # could have covered since, still lets the rover through (it used to wait for ever).
    o = _run("connected_cautious", 8.0, "v2i.latency_s: 0.45", "simulation.end_when_junction_cleared: true",
             "perception_source: oracle", "localization: ground_truth")
    assert not o.collision and o.end_reason == "junction cleared"
