"""The pole camera's calibration on rendered images of the blind corner (seed 003 §2.5, §3.4.1):
grid homography and the MLR correction of the RC car's box-centre error."""

import pytest

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.scenario import load_scenario

FILE = SCENARIOS / "blind_corner.yaml"
FAST = ["ego.stereo.mode: fast"]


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


def test_one_calibration_locates_a_walker_and_an_rc_car_alike():
    # A generated T junction with a 1.7 m pedestrian and the 0.15 m RC car, the pole camera
    # 2.5 m up close to the walker's lane: the pooled correction must fit both.
    import math

    import numpy as np

    from lbdrake.paths import DIAGRAMS_DIR

    b = build(load_scenario(DIAGRAMS_DIR / "scenario_family.yaml", "two_agents_connected", FAST))
    det, cam = b.diagram.GetSubsystemByName("camera_detector"), b.diagram.GetSubsystemByName("pole_camera")
    assert det.calibration.corrected_error_m < 0.1
    ctx = b.diagram.CreateDefaultContext()
    pc = b.plant.GetMyMutableContextFromRoot(ctx)
    for k, v in enumerate(b.world.vehicles):
        v.joint.set_pose(pc, [200.0 + 10 * k, 200.0], 0.0)
    for agent in b.agents:
        found = 0
        for k, s in enumerate(np.arange(0.0, agent.path.length, 1.5)):
            p = agent.path.point_at(s)
            agent.joint.set_pose(pc, list(p), agent.path.heading_at(s))
            xy = det.locate(cam.color_image_output_port().Eval(cam.GetMyContextFromRoot(ctx)).data, frame=k)
            agent.joint.set_pose(pc, [250.0, 250.0], 0.0)
            if len(xy):
                found += 1
                assert len(xy) == 1, (agent.name, p, xy)  # one object, not its parts
                assert np.linalg.norm(xy[0] - p) < 0.3, (agent.name, p, xy)
        assert found >= 3, agent.name
        assert math.isfinite(found)


def test_a_calibration_from_kept_renders_equals_a_fresh_one(connected_build, monkeypatch):
    # A sweep's worker calibrates every trial's site from the renders it kept: the result must be
    # the one fresh renders give, for another seed (the read noise) and another agent start too.
    import numpy as np

    from lbdrake.comms.stages import calibrate_pole_camera
    from lbdrake.perception import camera_calibration

    b = connected_build
    det, pole = b.diagram.GetSubsystemByName("camera_detector"), b.diagram.GetSubsystemByName("pole_camera")
    renders = []
    port = type(pole.color_image_output_port())
    eval_port = port.Eval
    monkeypatch.setattr(port, "Eval", lambda self, c: (renders.append(1), eval_port(self, c))[1])

    def calibration(start_s, seed, fresh):
        if fresh:
            camera_calibration.clear_kept_renders()
        renders.clear()
        infra = type("Infra", (), {"camera_detector": det, "pole_camera": pole})
        calibrate_pole_camera(b.diagram, b.world, infra, b.scenario.infrastructure_camera, [start_s], seed)
        return det.calibration, len(renders)

    kept, n_kept = calibration(-4.3, 7, fresh=False)
    fresh, n_fresh = calibration(-4.3, 7, fresh=True)
    assert n_kept == 1 < n_fresh  # only the empty scene rendered again
    for field in ("H", "mlr", "background"):
        np.testing.assert_array_equal(getattr(kept, field), getattr(fresh, field))
    assert kept.samples == fresh.samples and kept.corrected_error_m == fresh.corrected_error_m
    # A later start: its placements (from -4.5 m on the 0.5 m lattice) are a subset of those kept
    # for the start at -4.3 m (from -5 m), so only the empty scene is rendered.
    _, n_other = calibration(-3.6, 8, fresh=False)
    assert n_other == 1
