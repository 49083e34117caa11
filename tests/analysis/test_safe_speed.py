"""lbdrake safe-speed (lbdrake/analysis/safe_speed.py, evaluation/safe_speed_study.py): v*(s) by
hand on generated junctions — a wall at a known setback (the sight line past its corner), an
open corner (the whole lane seen) — the controller's caution and the analysis as one
computation, and the command on seed 003's junction."""

import numpy as np
import pytest
import yaml
from pydrake.math import RigidTransform, RollPitchYaw

from conftest import SCENARIOS
from lbdrake.analysis.safe_speed import AgentClass, Coverage, lane_needed_to_go, limits_at, profile
from lbdrake.builder import build
from lbdrake.control.caution import Phantom, detection_delay_s, stop_short_speed
from lbdrake.evaluation.safe_speed_study import run_safe_speed
from lbdrake.perception.occlusion_monitor import LidarCoverage
from lbdrake.scenario import load_scenario

WALKER = {
    "name": "walker",
    "model": "package://lbdrake/pedestrian.sdf",
    "arm": "hidden",
    "start_s_m": -3.0,
    "speed_mps": 1.4,
    "dynamics": {"wheelbase_m": 0.3, "cg_to_front_axle_m": 0.15},
}
SETBACK = 1.5


def _built(tmp_path, junction: dict):
    f = tmp_path / "j.yaml"
    f.write_text(
        yaml.safe_dump(
            {
                "j": {
                    "world": "junction",
                    "junction": {"approach_height_m": 1.7, **junction},
                    "agents": [WALKER],
                    "policy": "onboard_cautious",
                    "perception_source": "sensors",
                }
            }
        )
    )
    s = load_scenario(f, "j")
    built = build(s)
    return s, built, built.diagram.GetSubsystemByName("occlusion_monitor")


def _pose(built, s_body: float) -> RigidTransform:
    ctx = built.diagram.CreateDefaultContext()
    built.set_initial_conditions(ctx)
    z = built.plant.EvalBodyPoseInWorld(built.plant.GetMyContextFromRoot(ctx), built.ego.body).translation()[2]
    xy, yaw = built.ego.path.point_at(s_body), built.ego.path.heading_at(s_body)
    return RigidTransform(RollPitchYaw(0, 0, yaw), [xy[0], xy[1], z])


def test_behind_a_wall_the_lane_seen_is_the_sight_line_past_its_corner(tmp_path):
    # Rover path y = 0, +x; the inside corner's vertex at (0, SETBACK); the lane at x = 1.75.
    # From a sensor at x_s < 0 the sight line past the vertex reaches the lane at
    # y = SETBACK (1.75 - x_s) / (-x_s): that much of the lane a 1.7 m phantom cannot hide on.
    s, built, monitor = _built(tmp_path, {"setback_m": SETBACK})
    lane_x = s.occlusion_approaches[0].lane[0][0]
    (lidar,) = [cov for cov in monitor.coverages if isinstance(cov, LidarCoverage)]
    for s_body in (-4.0, -2.5, -1.5):
        X_WB = _pose(built, s_body)
        x_s = (X_WB @ lidar.X_BS).translation()[0]
        expected = SETBACK * (lane_x - x_s) / (-x_s)
        seen = monitor.visible_lengths_from(X_WB, coverages=[lidar])[0]
        assert seen == pytest.approx(min(expected, 12.0), abs=0.26), (s_body, x_s)  # lane sampled every 0.25 m
    built.release()


@pytest.mark.parametrize("per_channel", [False, True])
def test_v_star_behind_the_wall_is_the_stop_short_speed_by_hand(tmp_path, per_channel):
    # per_channel: each sensor's own view and latency (the lidar's 0.4 s, the stereo camera's
    # 0.5 s); else the slower latency from the edge of what they see together.
    s, built, monitor = _built(tmp_path, {"setback_m": SETBACK})
    c = built.controller
    lidar_s, stereo_s = c.channel_detection_s
    assert monitor.channel_names == ["lidar", "stereo"] and lidar_s < stereo_s == c.rover_limits.detection_s
    # A tall agent (every sensor sees it where a sight line reaches) as fast as the RC car.
    agent = AgentClass("runner", 1.7, 3.0, 0.25)
    z = _pose(built, 0.0).translation()[2]
    coverage = Coverage(monitor, channel_detection_s=c.channel_detection_s if per_channel else ())
    p = profile(
        "onboard",
        agent,
        built.ego.path,
        c.conflict_s,
        z,
        coverage,
        c.rover_limits,
        c.config.caution_margin_m,
        0.1,
        (-4.0, c.conflict_s[0]),
    )
    phantom, rover, margin = Phantom(3.0, 0.25), c.rover_limits, c.config.caution_margin_m
    checked = set()
    for k, s_body in enumerate(p.s):
        D = c.conflict_s[0] - s_body - rover.half_length_m
        if D - phantom.half_width_m < margin + 0.05:
            continue
        if p.seen_m[k, 0] >= lane_needed_to_go(D, rover, phantom) + 0.3:
            assert p.v_star[k] == pytest.approx(5.0)  # it may go at any speed: through first
            continue
        t_d = stereo_s
        if per_channel:  # by hand: the lidar at its own edge, or once the runner walks to it
            lidar_m, stereo_m = (
                monitor.visible_lengths_from(_pose(built, s_body), 1.7, [cov])[0] for cov in monitor.coverages
            )
            t_d = lidar_s if lidar_m >= stereo_m else min(stereo_s, (stereo_m - lidar_m) / 3.0 + lidar_s)
        # Not through at the speeds that matter: the fastest speed that stops margin short.
        v = stop_short_speed(D - phantom.half_width_m - margin, rover, detection_s=t_d)
        if p.through_from[k] > v + 0.05 and v < 5.0:  # (5 m/s: the fastest speed searched)
            assert p.v_star[k] == pytest.approx(v, abs=0.011)
            checked.add(t_d)
    assert len(checked) >= (2 if per_channel else 1)  # both channels' latencies, with them
    built.release()


def test_an_open_corner_shows_the_whole_lane_and_sets_no_limit(tmp_path):
    # No walls at the corner: the 12 m lane is in sight and reach; a walker needs less than that
    # to be outrun into the junction (lane_needed_to_go, by hand from the rover's limits).
    s, built, monitor = _built(tmp_path, {"occluded_corners": []})
    c = built.controller
    seen = monitor.visible_lengths_from(_pose(built, -1.0))[0]
    assert seen == pytest.approx(12.0, abs=0.26)
    D = c.conflict_s[0] + 1.0 - c.rover_limits.half_length_m
    assert lane_needed_to_go(D, c.rover_limits, Phantom(1.4, 0.25)) < seen
    p = profile(
        "onboard",
        AgentClass("walker", 1.7, 1.4, 0.25),
        built.ego.path,
        c.conflict_s,
        _pose(built, 0.0).translation()[2],
        Coverage(monitor),
        c.rover_limits,
        c.config.caution_margin_m,
        0.5,
        (-3.0, c.conflict_s[0]),
    )
    assert np.nanmin(p.v_star) == pytest.approx(5.0)
    built.release()


def test_the_controllers_caution_and_the_analysis_give_the_same_speed(tmp_path):
    # One computation: at the same state (position, speed, lane seen together and by each
    # sensor) the cautious controller's limit is the analysis's.
    s, built, monitor = _built(tmp_path, {"setback_m": SETBACK})
    c = built.controller
    ctx = c.CreateDefaultContext()
    rover, phantom = c.rover_limits, c.phantom
    for s_body, speed, seen, each in [
        (-3.0, 1.2, 0.5, (0.5, 0.3)),
        (-2.0, 0.8, 2.0, (1.0, 2.0)),
        (-1.2, 0.3, 6.0, (6.0, 0.0)),
        (-4.0, 2.0, 0.0, (0.0, 0.0)),
    ]:
        c.GetInputPort("visible_length").FixValue(ctx, [seen])
        c.GetInputPort("channel_visible_length").FixValue(ctx, list(each))
        D = np.asarray(c.conflict_s) - (s_body + rover.half_length_m)
        t_d = detection_delay_s(seen, each, c.channel_detection_s, phantom, rover.detection_s)
        lims = limits_at(D, np.array([seen]), speed, rover, phantom, c.config.caution_margin_m, np.array([t_d]))
        assert c.caution_speed(ctx, s_body, speed) == min(lim.speed_mps for lim in lims)
    built.release()


def test_seed003_onboard_has_no_safe_speed_for_the_rc_car_and_connected_no_limit(tmp_path):
    # Seed 003's junction: the 0.15 m RC car lies under the VLP-16's beams above the ground cut
    # (the lidar vouches for none of the lane), the stereo camera sees under a metre of it — far
    # less than the car would need to be outrun — so onboard sensing has no safe speed into the
    # junction (consistent with table 2: at 1.2 m/s it is hit in condition 3); the pole camera's
    # view of the lane lets the connected rover through at any speed.
    from lbdrake.cli import private_meshcat

    meshcat = private_meshcat(live=False)
    lines, paths = run_safe_speed(SCENARIOS / "blind_corner.yaml", "condition_3", [], tmp_path, 0.25, meshcat)
    onboard, connected = lines
    assert onboard.startswith("onboard    no safe speed into the junction")
    assert "lidar 0.0 m" in onboard and "rings land on 0.15 m above the 0.10 m ground cut" in onboard
    assert connected.startswith("connected  no limit up to 5.00 m/s") and "pole camera" in connected
    assert [p.name for p in paths] == ["safe_speed.csv", "safe_speed.png", "safe_speed_map.png", "safe_speed.html"]
    # The Meshcat page holds the path coloured per policy (its messages: msgpack in base64).
    import base64
    import re

    import msgpack

    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", paths[-1].read_text())
    objects = {m.get("path") for m in (msgpack.unpackb(base64.b64decode(b)) for b in blobs) if isinstance(m, dict)}
    assert {"/safe_speed/onboard", "/safe_speed/connected"} <= objects
    rows = (tmp_path / "safe_speed.csv").read_text().splitlines()
    assert rows[0].startswith("policy,agent,height_m") and len(rows) > 20


def test_bad_input_is_one_line_naming_the_field_before_anything_runs(tmp_path):
    import subprocess
    import sys

    def run(*sets):
        args = [
            sys.executable,
            "-m",
            "lbdrake.cli",
            "safe-speed",
            str(SCENARIOS / "blind_corner.yaml"),
            "--scenario",
            "condition_3",
            "--out",
            str(tmp_path / "o"),
            *sum((["--set", x] for x in sets), []),
        ]
        return subprocess.run(args, capture_output=True, text=True, timeout=300)

    r = run("occlusion_approaches: [{name: far, lane: [[1.75, 3.0], [1.75, 12.0]]}]")
    assert (
        r.returncode == 2
        and "field 'occlusion_approaches[0].lane': its first point [1.75, 3.0] is 3.00 m off" in r.stderr
    )
    r = run("occlusion_approaches: []")
    assert r.returncode == 2 and "field 'occlusion_approaches': no hidden approach to analyse" in r.stderr
    r = run("agents[0].speed_mps: 0.0")
    assert r.returncode == 2 and "field 'agents[0].speed_mps'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "o" / "safe_speed.csv").exists()


def test_sensitivity_varies_the_setback_only_on_a_generated_junction(tmp_path):
    from lbdrake.evaluation.safe_speed_study import SETBACKS_M, sensitivity_parameters
    from lbdrake.paths import DIAGRAMS_DIR

    generated = load_scenario(DIAGRAMS_DIR / "scenario_family.yaml", "seed003_onboard")
    world_file = load_scenario(DIAGRAMS_DIR / "blind_corner.yaml", "condition_3")
    labels = lambda s: [label for label, _, _ in sensitivity_parameters(s)]
    assert labels(generated)[0] == "wall setback" and "wall setback" not in labels(world_file)
    (setback,) = [v for label, _, v in sensitivity_parameters(generated) if label == "wall setback"]
    assert [value for value, _ in setback] == list(SETBACKS_M)
    # Every override is one the scenario takes (values the junction refuses are recorded as such).
    for _, _, values in sensitivity_parameters(world_file):
        for _, override in values:
            load_scenario(DIAGRAMS_DIR / "blind_corner.yaml", "condition_3", [override])


def test_agent_classes_from_the_command_line():
    from lbdrake.errors import ScenarioError
    from lbdrake.evaluation.safe_speed_study import parse_agent_class

    assert parse_agent_class("walker:1.7:1.5") == AgentClass("walker", 1.7, 1.5, 0.25, 0.25)
    assert parse_agent_class("cart:0.9:2.0:0.4") == AgentClass("cart", 0.9, 2.0, 0.4, 0.4)
    for bad in ("walker", "walker:1.7", "walker:0:1.5", "walker:1.7:-1", ":1.7:1.5", "w:1:2:3:4", "w:a:b"):
        with pytest.raises(ScenarioError, match=r"^--agent-class: expected NAME:HEIGHT_M:SPEED_MPS"):
            parse_agent_class(bad)


def test_on_an_x_junction_the_arm_that_binds_is_named(tmp_path):
    # Both arms cross the rover's path at one conflict point; the pole camera sees less of the
    # opposite arm than of the hidden one: that arm binds the connected rover, and is the one named.
    import re

    from lbdrake.paths import DIAGRAMS_DIR

    lines, _ = run_safe_speed(DIAGRAMS_DIR / "scenario_family.yaml", "x_junction_connected", [], tmp_path, 0.25)
    connected = [line for line in lines if line.startswith("connected")][0]
    assert "before 'cross_road_opposite'" in connected
    need, seen = map(
        float, re.search(r"only once ([\d.]+) m of the lane are vouched for \(([\d.]+) m are\)", connected).groups()
    )
    assert seen < need
