"""The pole camera's calibration comes from the scenario and the world, not from which agent is
listed first: its grid is the one the world draws, and its MLR fit pools every agent."""

import numpy as np
import pytest
from pydrake.geometry import Box, Role
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from conftest import MODELS, SCENARIOS
from lbdrake.builder import build
from lbdrake.paths import add_lbdrake_package
from lbdrake.scenario import InfrastructureCameraConfig, load_scenario


def _drawn_grid_lines(sdf):
    """x positions of the grid's lines along y, and y positions of those along x, from the world's
    calibration_grid visuals (thin boxes)."""
    builder = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    parser.AddModels(str(sdf))
    plant.Finalize()
    inspector = sg.model_inspector()
    body = plant.GetBodyByName("calibration_grid")
    xs, ys = [], []
    for gid in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()), Role.kIllustration):
        shape, X = inspector.GetShape(gid), inspector.GetPoseInFrame(gid)
        X_WG = plant.EvalBodyPoseInWorld(plant.CreateDefaultContext(), body) @ X
        assert isinstance(shape, Box)
        p = X_WG.translation()
        (xs if shape.depth() > shape.width() else ys).append(
            round(float(p[0] if shape.depth() > shape.width() else p[1]), 9)
        )
    return sorted(xs), sorted(ys)


def test_the_default_grid_is_the_one_blind_corner_sdf_draws():
    xs, ys = _drawn_grid_lines(MODELS / "blind_corner.sdf")
    cam_xs, cam_ys = InfrastructureCameraConfig().grid_xy()
    assert xs == pytest.approx(list(cam_xs), abs=1e-9)
    assert ys == pytest.approx(list(cam_ys), abs=1e-9)


def test_the_mlr_fit_does_not_depend_on_which_agent_is_listed_first():
    base = ["policy: connected", "perception_source: sensors", "localization: ground_truth"]
    second = (
        "{name: rc_car_2, model: 'package://lbdrake/rc_car.sdf', path: [[2.6, 0.75], [2.6, -12.0]], "
        "start_s_m: -6.0, speed_mps: 2.0}"
    )
    first = "{name: rc_car, start_s_m: -4.5}"
    fits = []
    for agents in (f"agents: [{first}, {second}]", f"agents: [{second}, {first}]"):
        built = build(load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3", base + [agents]))
        det = next(s for s in built.diagram.GetSystems() if s.get_name() == "camera_detector")
        fits.append(det.calibration)
    a, b = fits
    np.testing.assert_array_equal(a.mlr, b.mlr)
    np.testing.assert_array_equal(a.H, b.H)
    assert a.samples == b.samples > 12  # both agents' placements are in it
