"""Seed 003 reproduction machinery: trial plans, resume, classification, the detection recorder,
low-light exposure and the Meshcat extras of the connected policies."""

import json

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform

from conftest import DIAGRAMS
from lbdrake.builder import build
from lbdrake.evaluation import seed003
from lbdrake.perception.camera_detector import ReadNoise, expose
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.scenario import load_scenario
from lbdrake.sim.detection_recorder import DetectionRecorder


def test_table2_plan_is_ten_seeded_trials_per_condition_and_policy():
    specs = seed003.table2_specs(10)
    assert len(specs) == 3 * 2 * 10
    assert len({s.key for s in specs}) == len(specs)
    speeds = [s.meta["rc_speed_mps"] for s in specs if s.meta["condition"] == "condition_3"
              and s.meta["policy"] == "onboard"]
    # The same draw for both policies (common random numbers) and on every call.
    assert speeds == [s.meta["rc_speed_mps"] for s in specs if s.meta["condition"] == "condition_3"
                      and s.meta["policy"] == "connected"]
    assert speeds == [s.meta["rc_speed_mps"] for s in seed003.table2_specs(10)
                      if s.meta["condition"] == "condition_3" and s.meta["policy"] == "onboard"]
    lo, hi = seed003.RC_SPEED_RANGE
    assert all(lo <= v <= hi for v in speeds)
    # Every trial's overrides load: bad plans fail here, not an hour into a run.
    for s in specs[:: 10]:
        sc = load_scenario(s.file, s.scenario, s.overrides)
        assert sc.perception_source == "sensors" and sc.localization == "ekf"
        assert sc.agents[0].speed_mps == pytest.approx(s.meta["rc_speed_mps"], abs=1e-4)


def test_rc_speeds_follow_the_paper_distribution():
    v = np.array(seed003.rc_speeds(4000, seed=1))
    assert abs(v.mean() - seed003.RC_SPEED_MEAN) < 0.04
    assert abs(v.std() - seed003.RC_SPEED_SD) < 0.05      # clipping at 1.5 / 4.5 m/s trims ~3 %


def test_table8_and_matrix_plans_cover_every_case_and_cell():
    t8 = seed003.table8_specs(2)
    assert sorted({s.meta["case"] for s in t8}) == list(range(1, 11))
    for s in t8[::2]:
        sc = load_scenario(s.file, s.scenario, s.overrides)
        assert sc.policy == "connected" and 2.0 <= sc.ego.cruise_speed_mps <= 2.5
    m = seed003.matrix_specs(1)
    cells = {(s.meta["policy"], s.meta["latency_s"], s.meta["loss"]) for s in m}
    assert len(cells) == 2 + 2 * 16
    sc = load_scenario(m[-1].file, m[-1].scenario, m[-1].overrides)
    assert sc.v2i.latency_s == 0.5 and sc.v2i.loss == 0.5 and sc.simulation.end_when_junction_cleared


def test_run_specs_resumes_and_records_errors(tmp_path, monkeypatch):
    specs = seed003.table8_specs(2)[:4]
    calls, failing = [], [True]

    def fake(spec):
        calls.append(spec.key)
        if spec.key.endswith("02") and failing[0]:
            raise_here = {"status": "error", "error": "RuntimeError: boom"}
            return dict(key=spec.key, part=spec.part, **spec.meta, **raise_here)
        return dict(key=spec.key, part=spec.part, status="ok", collision=False, **spec.meta)

    monkeypatch.setattr(seed003, "run_trial", fake)
    first = seed003.run_specs(specs, tmp_path, jobs=1, progress=lambda m: None)
    assert len(first) == 4 and sum(r["status"] == "error" for r in first) == 2
    assert json.loads((tmp_path / "table8" / f"{specs[1].key}.json").read_text())["error"] == "RuntimeError: boom"
    calls.clear()
    failing[0] = False
    again = seed003.run_specs(specs, tmp_path, jobs=1, progress=lambda m: None)
    # Finished trials are not repeated; the ones that raised are.
    assert sorted(calls) == sorted(s.key for s in specs if s.key.endswith("02"))
    assert all(r["status"] == "ok" for r in again)
    assert not list(tmp_path.rglob("*.tmp"))


def test_outcome_classification():
    base = dict(status="ok", collision=False, threat="rc_car", min_gap_m=2.0, stopped=True,
                brake_cause="rc_car", brake_onset_s=1.0, slow_onset_s=None)
    assert seed003.outcome_label(base) == "stopped for RC car"
    assert seed003.outcome_label({**base, "min_gap_m": 0.2}) == "near miss"
    assert seed003.outcome_label({**base, "collision": True, "collision_speed_mps": 3.2}).startswith("collision")
    assert seed003.table8_status(base) == "S"
    assert seed003.table8_status({**base, "brake_cause": "far_wall", "slow_onset_s": 0.3}) == "Y"
    assert seed003.table8_status({**base, "brake_cause": "inside_corner_wall", "slow_onset_s": None}) == "F"
    assert seed003.table8_status({"status": "error"}) == "E"


def _obstacle(p, source="lidar", stamp=0.0):
    return Obstacle(id=1, name="", source=source, stamp=stamp, p_W=p, yaw=0.0, half_extents=(0.2, 0.1))


def test_detection_recorder_credits_the_first_report_near_the_agent_only():
    rec = DetectionRecorder(["lidar", "v2i"], [(1, 0.25)], ego_body=0, rate_hz=20.0)
    ctx = rec.CreateDefaultContext()
    poses = [RigidTransform([0.0, 0.0, 0.0]), RigidTransform([1.75, 2.0, 0.0])]
    rec.GetInputPort("body_poses").FixValue(ctx, poses)
    # A detection of the rover itself, and nothing on the link.
    rec.GetInputPort("obstacles_lidar").FixValue(ctx, ObstacleList((_obstacle((0.1, 0.0)),)))
    rec.GetInputPort("obstacles_v2i").FixValue(ctx, ObstacleList())
    ctx.SetTime(0.5)
    rec.CalcForcedDiscreteVariableUpdate(ctx, ctx.get_mutable_discrete_state())
    assert np.all(np.isinf(rec.GetOutputPort("first_found_s").Eval(ctx)))
    # The agent, 0.3 m off its centre: credited at this time, and never later.
    rec.GetInputPort("obstacles_v2i").FixValue(ctx, ObstacleList((_obstacle((1.75, 2.3), "camera", 0.9),)))
    ctx.SetTime(1.0)
    state = ctx.get_mutable_discrete_state()
    rec.CalcForcedDiscreteVariableUpdate(ctx, state)
    ctx.SetTime(1.5)
    rec.CalcForcedDiscreteVariableUpdate(ctx, ctx.get_mutable_discrete_state())
    found = rec.first_found(ctx)
    assert found["v2i"] == [1.0] and np.isinf(found["lidar"][0])


def test_low_light_gain_restores_the_exposure_and_amplifies_the_noise():
    img = np.full((64, 64, 4), 120, np.uint8)
    noise = ReadNoise(2.0, (64, 64, 3), seed=0).frame(0)
    bright, dark = expose(img, 1.0, noise), expose(img, 0.35, noise)
    assert abs(dark.mean() - bright.mean()) < 3.0
    assert dark.std() == pytest.approx(bright.std() / 0.35, rel=0.15)
    # Past the gain limit the image stays dark.
    from lbdrake.perception.camera_detector import MAX_GAIN
    assert expose(img, 0.02, noise).mean() == pytest.approx(120 * 0.02 * MAX_GAIN, abs=3.0)


def test_meshcat_shows_the_controller_the_junction_and_the_camera_view():
    meshcat = Meshcat()
    scenario = load_scenario(DIAGRAMS / "blind_corner.yaml", "condition_3",
                             ["policy: connected_cautious", "ego.stereo.mode: fast"])
    build(scenario, meshcat=meshcat)
    for path in ("/controller/mode", "/controller/prediction/0", "/controller/phantom/cross_road",
                 "/junction/conflict_zone/cross_road", "/infrastructure/camera_frustum"):
        assert meshcat.HasPath(path), path


@pytest.mark.parametrize("policy", ["onboard_cautious", "connected_cautious"])
def test_cautious_policies_build_on_the_oracle_reference(policy):
    # Caution needs the occlusion monitor; without the stereo camera it relies on the lidar.
    scenario = load_scenario(DIAGRAMS / "blind_corner.yaml", "condition_3",
                             [f"policy: {policy}", "perception_source: oracle", "localization: ground_truth"])
    built = build(scenario)
    names = {s.get_name() for s in built.diagram.GetSystems()}
    assert "occlusion_monitor" in names and "stereo_depth" not in names


def test_a_rover_held_by_caution_alone_ends_the_run():
    from lbdrake.sim.runner import simulate
    scenario = load_scenario(DIAGRAMS / "blind_corner.yaml", "condition_3", [
        "policy: onboard_cautious", "perception_source: oracle", "localization: ground_truth",
        "simulation: {duration_s: 10.0, end_when_junction_cleared: true, end_after_caution_standstill_s: 2.0}"])
    o = simulate(scenario, name="condition_3").outcome
    # Nothing on the rover can vouch for the lane at RC-car height: it waits short of it.
    assert o.end_reason == "held by caution" and not o.collision and o.junction_clear_s is None
    assert o.sim_time_s < 8.0
