"""The physics expectation of a blind-corner case against hand computations: fields of view,
sight lines through the channels, pipeline latencies from the configs, and the stop and clear
verdicts on both sides of their boundaries (stopping distance v t_d + v tau - a tau^2 / 2 +
v^2 / 2a, a = min(mu g, a_max), plus the stop margin)."""

import dataclasses as dc
import math

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.analysis.feasibility import (
    Latency,
    case_of,
    channel_latencies,
    expect,
    expect_case,
    first_observation,
    lidar_channel,
    stereo_channel,
)
from lbdrake.analysis.model_boxes import BodyExtent, model_boxes, read_boxes
from lbdrake.analysis.motion import AgentMotion, RoverMotion
from lbdrake.analysis.visibility import Occluders
from lbdrake.control.path import Path
from lbdrake.geometry.camera import project
from lbdrake.perception.pipeline_latency import onboard_detection_s, pole_camera_confirmation_s
from lbdrake.scenario import AgentConfig, EgoConfig, Scenario, load_scenario
from lbdrake.sensors.infrastructure_camera import camera_pose, intrinsics
from lbdrake.sensors.lidar import LidarConfig
from lbdrake.sensors.stereo_camera import StereoCameraConfig
from lbdrake.vehicle.vehicle_forces import GRAVITY
from lbdrake.worlds.junction import JunctionConfig, generate

PEDESTRIAN = "package://lbdrake/pedestrian.sdf"
NO_LATENCY = Latency(())


def _extent(uri: str) -> BodyExtent:
    return BodyExtent.of(model_boxes(uri))


def _standing(uri: str, x: float, y: float, heading: float) -> AgentMotion:
    """An agent standing at (x, y) facing ``heading``."""
    c, s = math.cos(heading), math.sin(heading)
    path = Path([[x - c, y - s], [x + c, y + s]])
    return AgentMotion("agent", path, _extent(uri), np.array([0.0, 1.0]), np.array([1.0, 1.0]))


def _rover_with_body_at(x: float) -> RoverMotion:
    rover = _extent("package://lbdrake/rover.sdf")
    return RoverMotion(front_x0_m=x + rover.front_m, speed_mps=0.0, extent=rover)


def _at_bearing(deg: float, r: float, uri: str = PEDESTRIAN) -> AgentMotion:
    b = math.radians(deg)
    return _standing(uri, r * math.cos(b), r * math.sin(b), b + math.pi / 2)


def test_a_120_degree_forward_lidar_does_not_see_an_agent_at_bearing_70():
    cut, rings = 0.1, 3
    livox = lidar_channel(LidarConfig(preset="Livox-HAP"), cut, rings, NO_LATENCY)
    spinning = lidar_channel(LidarConfig(preset="VLP-16"), cut, rings, NO_LATENCY)
    rover, open_road = _rover_with_body_at(0.0), Occluders.of([])
    # The Livox HAP's 120 degrees about the lidar's x axis: bearings within +-60 degrees.
    at_70 = livox.view(rover, _at_bearing(70.0, 3.0), open_road, [0.0])
    assert at_70.in_sight[0] and not at_70.in_fov[0] and not at_70.observed[0]
    assert livox.view(rover, _at_bearing(50.0, 3.0), open_road, [0.0]).observed[0]
    assert spinning.view(rover, _at_bearing(70.0, 3.0), open_road, [0.0]).observed[0]
    # Turning the sector (fov_center_deg) brings bearing 70 in.
    turned = lidar_channel(LidarConfig(preset="Livox-HAP", fov_center_deg=40.0), cut, rings, NO_LATENCY)
    assert turned.view(rover, _at_bearing(70.0, 3.0), open_road, [0.0]).observed[0]


def test_the_lidar_channel_counts_the_rings_of_the_closed_form():
    # The RC car crossing in front of a Pandar40, 0.2 m wide along the sight line, its near face
    # at d: the beams whose interval [(h - top) / tan|e| - 0.2, (h - cut) / tan|e|] holds d.
    car = _extent("package://lbdrake/rc_car.sdf")
    cfg = LidarConfig(preset="Pandar40")
    cut, h = 0.1, cfg.mount.xyz[2]
    pandar = lidar_channel(cfg, cut, 3, NO_LATENCY)
    rover, open_road = _rover_with_body_at(0.0), Occluders.of([])
    for d, hand in ((4.55, 3), (4.70, 2), (5.17, 3), (5.30, 2)):
        on_it = [
            e
            for e in cfg.resolved().elevations_deg
            if e < 0
            and (h - car.top_m) / math.tan(math.radians(-e)) - 2 * car.half_width_m
            <= d
            <= (h - cut) / math.tan(math.radians(-e))
        ]
        assert len(on_it) == hand
        crossing = _standing("package://lbdrake/rc_car.sdf", d + car.half_width_m, 0.0, -math.pi / 2)
        view = pandar.view(rover, crossing, open_road, [0.0])
        assert view.rings.tolist() == [hand] and bool(view.observed[0]) == (hand >= 3), d


def test_the_stereo_camera_sees_within_its_frustum_and_depth():
    cfg = StereoCameraConfig()
    stereo = stereo_channel(cfg, 0.1, NO_LATENCY)
    rover, open_road = _rover_with_body_at(0.0), Occluders.of([])
    cam_x = cfg.mount.xyz[0]
    inside = cfg.hfov_deg / 2 - 10.0  # bearings from the camera, inside and outside
    for bearing, depth, seen in (
        (0.0, 5.0, True),
        (0.0, cfg.max_depth_m + 1.0, False),
        (inside, 4.0, True),
        (cfg.hfov_deg / 2 + 10.0, 4.0, False),
    ):
        b = math.radians(bearing)
        agent = _standing(PEDESTRIAN, cam_x + depth, depth * math.tan(b) + cfg.mount.xyz[1], 0.0)
        assert bool(stereo.view(rover, agent, open_road, [0.0]).observed[0]) == seen, (bearing, depth)


def test_the_first_sight_of_a_walker_is_where_its_far_corner_crosses_the_sight_line():
    # Lidar at x = -2 on the rover's path, the inside corner's vertex at (0, 0.75): the line
    # y = 0.75 (x + 2) / 2. The walker (0.5 m wide) comes down the lane x = 1.75; its front
    # corner at x = 1.75 + 0.25 crosses the line first, at y = 0.75 (2.0 + 2) / 2 = 1.5.
    config = JunctionConfig()
    occ = Occluders.of(read_boxes(generate(config).sdf))
    ped = _extent(PEDESTRIAN)
    y0, v = 6.0, 1.4
    path = Path([[1.75, 12.0], [1.75, -12.0]])
    s0 = 12.0 - y0 - ped.front_m
    walker = AgentMotion("walker", path, ped, np.array([0.0, 10.0]), np.array([s0, s0 + 10.0 * v]))
    lidar = lidar_channel(LidarConfig(), 0.1, 3, NO_LATENCY)
    timing = first_observation(lidar, _rover_with_body_at(-2.0), walker, occ, t_max=6.0)
    y_sight = 0.75 * (1.75 + ped.half_width_m + 2.0) / 2.0
    assert timing.first_in_sight_s == pytest.approx((y0 - y_sight) / v, abs=1e-5)
    assert timing.first_observed_s == pytest.approx(timing.first_in_sight_s, abs=1e-5)
    assert timing.limited_by == "sight line"


def test_channel_latencies_add_up_the_configured_pipeline():
    s = Scenario(perception_source="sensors", policy="connected")
    lat = channel_latencies(s)
    scan = 1.0 / s.ego.lidars[0].resolved().rotation_rate_hz  # VLP-16: 10 Hz
    trk = s.obstacle_detector.tracker
    confirm = (trk.confirm_hits - 1 + trk.velocity_checks) * scan
    control = 1.0 / s.controller.rate_hz
    proc = s.obstacle_detector.processing_latency_s
    assert lat["lidar"].total_s == pytest.approx(scan + confirm + proc + control)
    assert lat["stereo"].total_s == pytest.approx(1.0 / s.ego.stereo.rate_hz + scan + confirm + proc + control)
    cam = s.infrastructure_camera
    cam_processing = getattr(cam.detector, "processing_latency_s", 0.0)
    assert lat["pole_camera"].total_s == pytest.approx(
        (1.0 + cam.detector.tracker.confirm_hits - 1) / cam.rate_hz
        + cam_processing
        + 1.0 / s.v2i.rate_hz
        + s.v2i.latency_s
        + control
    )
    # A faster lidar shortens its channel; the V2I latency lengthens only the camera's.
    faster = dc.replace(
        s, ego=dc.replace(s.ego, lidars=[LidarConfig(preset="Pandar40")]), v2i=dc.replace(s.v2i, latency_s=0.3)
    )
    lat2 = channel_latencies(faster)
    assert lat2["lidar"].total_s == pytest.approx(lat["lidar"].total_s - 3 * (scan - 1.0 / 20.0))
    assert lat2["pole_camera"].total_s == pytest.approx(lat["pole_camera"].total_s + 0.3 - s.v2i.latency_s)
    oracle = channel_latencies(dc.replace(s, perception_source="oracle"))
    # The oracle's onboard pipeline is the sensor stack's (0 = derived): capture at the scan rate,
    # then the detector's processing and the tracker's confirmation -- the lidar channel's total.
    assert oracle["lidar"].total_s == pytest.approx(lat["lidar"].total_s)
    assert channel_latencies(dc.replace(faster, perception_source="oracle"))["lidar"].total_s == pytest.approx(
        lat2["lidar"].total_s
    )
    fixed = dc.replace(
        s, perception_source="oracle", oracle=dc.replace(s.oracle, onboard_rate_hz=5.0, onboard_latency_s=0.5)
    )
    assert channel_latencies(fixed)["lidar"].total_s == pytest.approx(0.2 + 0.5 + control)
    # The oracle's stereo rule reaches the controller as its lidar rule does.
    assert oracle["stereo"].total_s == pytest.approx(oracle["lidar"].total_s)


def test_the_policy_and_perception_source_set_the_channels_and_their_rules():
    from lbdrake.analysis.feasibility import policy_channels

    def names(**kw):
        return [c.name for c in policy_channels(dc.replace(Scenario(), **kw))]

    assert names(policy="onboard", perception_source="sensors") == ["lidar", "stereo"]
    assert names(policy="connected_cautious", perception_source="sensors") == ["lidar", "stereo", "pole_camera"]
    assert names(policy="onboard_cautious", perception_source="oracle") == ["lidar"]  # the lidar rule alone
    assert names(policy="connected", perception_source="oracle") == ["lidar", "pole_camera"]
    with_stereo = dc.replace(Scenario().oracle, model_stereo=True)
    assert names(policy="connected", perception_source="oracle", oracle=with_stereo) == [
        "lidar",
        "stereo",
        "pole_camera",
    ]
    no_stereo = dc.replace(Scenario().ego, stereo=StereoCameraConfig(enabled=False))
    assert names(policy="onboard", perception_source="sensors", ego=no_stereo) == ["lidar"]
    # The detector's ground cut and ring count, or the oracle's own.
    s = dc.replace(Scenario(), oracle=dc.replace(Scenario().oracle, lidar_min_rings=5, lidar_ground_clearance_m=0.2))
    oracle_lidar = policy_channels(dc.replace(s, perception_source="oracle"))[0]
    assert (oracle_lidar.rule.min_rings, oracle_lidar.rule.ground_cut_m) == (5, 0.2)
    sensors_lidar = policy_channels(dc.replace(s, perception_source="sensors"))[0]
    det = s.obstacle_detector
    assert (sensors_lidar.rule.min_rings, sensors_lidar.rule.ground_cut_m) == (det.min_rings, det.ground_clearance_m)


# --------------------------------------------------------------------------------------------
# Stop and clear at their boundaries: a walker in the open (no walls), seen by the lidar from
# the start, so the rover knows of it after exactly the lidar's latency.

ROVER_SPEED = 2.0
WALKER_SPEED = 1.4


def _open_scenario(lane_x: float, walker_front_y: float, stop_margin_m: float | None = None) -> Scenario:
    ego = EgoConfig(
        path=[[0.0, 0.0], [20.0, 0.0]],
        start_s_m=0.0,
        cruise_speed_mps=ROVER_SPEED,
        stereo=StereoCameraConfig(enabled=False),
    )
    walker = AgentConfig(
        name="walker",
        model=PEDESTRIAN,
        path=[[lane_x, 12.0], [lane_x, -12.0]],
        start_s_m=12.0 - walker_front_y,
        speed_mps=WALKER_SPEED,
    )
    s = Scenario(
        world="junction",
        junction=JunctionConfig(occluded_corners=[], far_wall=False),
        perception_source="sensors",
        policy="onboard",
        ego=ego,
        agents=[walker],
    )
    if stop_margin_m is not None:
        s = dc.replace(s, controller=dc.replace(s.controller, stop_margin_m=stop_margin_m))
    return s


def _hand_stop_need(s: Scenario, v: float) -> float:
    d = s.ego.dynamics
    a = min(s.friction_mu * GRAVITY, d.max_decel_mps2)
    tau = d.lag_time_constant_s
    return v * d.dead_time_s + v * tau - a * tau**2 / 2 + v**2 / (2 * a) + s.controller.stop_margin_m


def _hand_lidar_latency(s: Scenario) -> float:
    scan = 1.0 / s.ego.lidars[0].resolved().rotation_rate_hz
    trk = s.obstacle_detector.tracker
    return (
        scan * (1 + trk.confirm_hits - 1 + trk.velocity_checks)
        + s.obstacle_detector.processing_latency_s
        + 1.0 / s.controller.rate_hz
    )


@pytest.mark.parametrize("margin", [None, 0.0])
@pytest.mark.parametrize("excess", [0.01, -0.01])
def test_stopping_short_is_feasible_exactly_when_the_room_covers_the_need(excess, margin):
    walker_y = 2.0  # close enough that the rover cannot clear ahead of it
    base = _open_scenario(3.0, walker_y, margin)
    need = _hand_stop_need(base, ROVER_SPEED)
    front_known = ROVER_SPEED * _hand_lidar_latency(base)
    # Zone near edge = lane - walker half width - safety distance; room = it - front then.
    lane_x = front_known + need + excess + _extent(PEDESTRIAN).half_width_m + base.controller.safety_distance_m
    (e,) = expect_case(_open_scenario(lane_x, walker_y, margin)).agents
    (lidar,) = e.channels
    assert lidar.first_observed_s == 0.0 and e.known_by == "lidar"
    assert e.known_s == pytest.approx(_hand_lidar_latency(base))
    assert e.stop_need_m == pytest.approx(need)
    assert e.room_m == pytest.approx(need + excess, abs=1e-9)
    assert not e.clear_feasible and not e.agent_passes_first
    assert e.stop_feasible == (excess > 0)
    # Braking fully, it is at rest (stopping distance on) before the walker has gone: short of
    # the zone by room - stopping distance = stop margin + excess.
    d = base.ego.dynamics
    at_rest = e.known_s + d.dead_time_s + ROVER_SPEED / min(d.max_decel_mps2, 0.85 * GRAVITY) + d.lag_time_constant_s
    assert e.conflict.agent_leaves_s > at_rest + 0.05
    assert e.yield_room_m == pytest.approx(base.controller.stop_margin_m + excess, abs=1e-6)
    if excess > 0:
        assert e.expected_class == "stops short" and e.avoidable
    elif base.controller.stop_margin_m > 0:
        assert e.expected_class == "brakes and lets it pass" and e.avoidable
    else:
        assert e.expected_class.startswith("unavoidable: known at") and not e.avoidable


@pytest.mark.parametrize("slack", [0.01, -0.01])
def test_going_through_is_feasible_exactly_when_the_rear_clears_before_the_agent_arrives(slack):
    lane_x = 1.0
    rover, ped = _extent("package://lbdrake/rover.sdf"), _extent(PEDESTRIAN)
    safety = Scenario().controller.safety_distance_m
    # The rear passes the lane's far edge at (lane + half width + rover length) / v; the walker's
    # front reaches the rover's corridor (half width + safety distance) at (y0 - edge) / u.
    clears = (lane_x + ped.half_width_m + rover.length_m) / ROVER_SPEED
    edge = rover.half_width_m + safety
    y0 = edge + WALKER_SPEED * (clears + slack)
    (e,) = expect_case(_open_scenario(lane_x, y0)).agents
    assert e.conflict.rover_clears_s == pytest.approx(clears)
    assert e.clear_slack_s == pytest.approx(slack, abs=1e-9)
    assert e.room_m < 0 and not e.stop_feasible  # too close to stop short
    assert e.clear_feasible == (slack > 0) == e.avoidable
    if slack > 0:
        assert e.expected_class == "goes through"
    else:
        assert e.expected_class.startswith("unavoidable")


# --------------------------------------------------------------------------------------------
# Seed 003 condition 3 (robot 0.5 m, RC car 4.5 m from the corner): it collides 10/10 onboard.


def test_seed003_condition_3_is_unavoidable_onboard_and_stoppable_connected():
    s = load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3")
    onboard = expect_case(s)
    (e,) = onboard.agents
    lidar = next(c for c in e.channels if c.channel == "lidar")
    car = _extent(s.agents[0].model)
    h, cut = s.ego.lidars[0].mount.xyz[2], s.obstacle_detector.ground_clearance_m
    # Three VLP-16 rings land on the 0.15 m car only with its top face seen from within
    # (h - cut) / tan 15 deg of the lidar (test_visibility.py): the lidar is then at least at
    # x = near edge - that, and the rover's front half a length further.
    reach = (h - cut) / math.tan(math.radians(15.0))
    near_edge = s.agents[0].path[0][0] - car.half_width_m
    mount_x = s.ego.lidars[0].mount.xyz[0]
    case = case_of(s)
    if math.isfinite(lidar.first_observed_s):
        assert float(case.rover.body_x(lidar.first_observed_s)) + mount_x >= near_edge - reach - 1e-6
    front_known = (
        near_edge - reach - mount_x + case.rover.extent.front_m + s.ego.cruise_speed_mps * _hand_lidar_latency(s)
    )
    room_bound = near_edge - s.controller.safety_distance_m - front_known
    need = _hand_stop_need(s, s.ego.cruise_speed_mps)
    assert e.stop_need_m == pytest.approx(need)
    assert room_bound < need
    assert e.room_m <= room_bound + 1e-9 and not e.stop_feasible
    assert not e.clear_feasible and not onboard.avoidable
    assert e.expected_class.startswith("unavoidable")
    # Connected: the pole camera has the car in its image from the start (projection by hand).
    connected = dc.replace(s, policy="connected")
    cam = connected.infrastructure_camera
    (ec,) = expect_case(connected).agents
    xy, _ = case.agents[0].poses([0.0])
    uv = project(np.array([[xy[0, 0], xy[0, 1], car.top_m / 2]]), camera_pose(cam), *intrinsics(cam))[0]
    assert 0 <= uv[0] < cam.width and 0 <= uv[1] < cam.height
    camera = next(c for c in ec.channels if c.channel == "pole_camera")
    assert camera.first_observed_s == 0.0
    assert ec.known_by == "pole_camera" and ec.known_s == pytest.approx(
        channel_latencies(connected)["pole_camera"].total_s
    )
    start_front = s.ego.path[0][0] + s.ego.start_s_m
    room = near_edge - s.controller.safety_distance_m - (start_front + s.ego.cruise_speed_mps * ec.known_s)
    assert ec.room_m == pytest.approx(room)
    assert ec.stop_feasible == (room >= need) and ec.stop_feasible
    assert ec.avoidable


def test_the_mirrored_junction_gives_the_same_lidar_expectation():
    def case(side: str):
        g = generate(JunctionConfig(hidden_side=side))
        agent = AgentConfig(path=g.agent_paths["hidden"], start_s_m=-4.5)
        s = Scenario(
            world="junction",
            junction=g.config,
            perception_source="sensors",
            ego=EgoConfig(path=g.rover_path, start_s_m=-0.5, stereo=StereoCameraConfig(enabled=False)),
            agents=[agent],
        )
        return expect_case(s).agents[0]

    left, right = case("left"), case("right")
    assert right.conflict.side == -left.conflict.side
    for name in ("known_s", "room_m", "clear_slack_s"):
        assert getattr(right, name) == pytest.approx(getattr(left, name), abs=1e-6), name
    assert right.channels[0].first_in_sight_s == pytest.approx(left.channels[0].first_in_sight_s, abs=1e-5)


def test_expect_reports_every_agent_and_the_case_is_avoidable_only_if_each_is():
    s = load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3")
    late = dc.replace(s.agents[0], name="late_car", start_s_m=s.agents[0].start_s_m - 20.0)
    two = dc.replace(s, policy="connected", agents=[s.agents[0], late])
    result = expect(case_of(two))
    assert [e.agent for e in result.agents] == ["rc_car", "late_car"]
    # 20 m further back at 2.975 m/s the second car arrives 6.7 s later: the rover clears first.
    assert result.agents[1].clear_feasible and result.avoidable
    onboard = expect(case_of(dc.replace(two, policy="onboard")))
    assert not onboard.avoidable and onboard.deciding.agent == "rc_car"
    assert onboard.get("avoidable") is False and onboard.summary.startswith("rc_car: unavoidable")


def test_the_caution_counts_the_slower_onboard_channel_and_the_cameras_confirmation():
    s = Scenario(perception_source="sensors", policy="connected")
    lat, control = channel_latencies(s), 1.0 / s.controller.rate_hz
    # Stereo's frame and the next lidar scan make it the slower onboard channel; the controller's
    # response time already counts the control period.
    assert onboard_detection_s(s) == pytest.approx(lat["stereo"].total_s - control)
    no_stereo = dc.replace(s, ego=dc.replace(s.ego, stereo=dc.replace(s.ego.stereo, enabled=False)))
    assert onboard_detection_s(no_stereo) == pytest.approx(lat["lidar"].total_s - control)
    cam = s.infrastructure_camera
    assert pole_camera_confirmation_s(s) == pytest.approx(
        cam.detector.tracker.confirm_hits / cam.rate_hz + getattr(cam.detector, "processing_latency_s", 0.0)
    )
    # The builder gives the controller exactly these.
    from lbdrake.builder import build

    cautious = load_scenario(
        SCENARIOS / "blind_corner.yaml", "condition_3", ["policy: connected_cautious", "perception_source: sensors"]
    )
    built = build(cautious)
    try:
        assert built.controller.rover_limits.detection_s == pytest.approx(onboard_detection_s(cautious))
        assert built.controller.camera_confirmation_s == pytest.approx(pole_camera_confirmation_s(cautious))
        # And per occlusion-monitor channel, in its order, each channel's own (lidar 0.4 s, stereo 0.5 s).
        monitor = built.diagram.GetSubsystemByName("occlusion_monitor")
        lat_c = channel_latencies(cautious)
        assert monitor.channel_names == ["lidar", "stereo"]
        assert built.controller.channel_detection_s == pytest.approx(
            (lat_c["lidar"].total_s - control, lat_c["stereo"].total_s - control)
        )
    finally:
        built.release()
