"""The agent models of issue 13 item 4 (models/pedestrian.sdf, models/small_car.sdf): they parse,
carry the link "body" the builder drives, stand on the ground like rc_car.sdf, and their collision
geometry has the sizes and masses their files state; the inertia is the boxes' at one density."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.geometry import Box, Role
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from conftest import MODELS
from lbdrake.paths import add_lbdrake_package

# (file, mass kg, collision bounding box min, max in the body frame): a walking adult 0.3 m deep
# x 0.5 m wide x 1.7 m tall standing on the ground; a small city car 3.5 x 1.6 x 1.5 m with
# 0.15 m ground clearance.
MODELS_STATED = [
    ("pedestrian.sdf", 70.0, (-0.15, -0.25, 0.0), (0.15, 0.25, 1.7)),
    ("small_car.sdf", 900.0, (-1.75, -0.8, 0.15), (1.75, 0.8, 1.5)),
]


def _collision_boxes(file):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    (instance,) = parser.AddModels(str(MODELS / file))
    plant.Finalize()
    body = plant.GetBodyByName("body", instance)
    inspector = scene_graph.model_inspector()
    boxes = []
    for gid in plant.GetCollisionGeometriesForBody(body):
        shape, X_BG = inspector.GetShape(gid), inspector.GetPoseInFrame(gid)
        assert isinstance(shape, Box)
        np.testing.assert_allclose(X_BG.rotation().matrix(), np.eye(3))
        boxes.append((X_BG.translation(), np.array([shape.width(), shape.depth(), shape.height()])))
    visuals = inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()), Role.kPerception)
    return plant, body, boxes, visuals


@pytest.mark.parametrize("file,mass,lo,hi", MODELS_STATED)
def test_agent_model_has_its_stated_size_and_mass(file, mass, lo, hi):
    plant, body, boxes, visuals = _collision_boxes(file)
    assert plant.num_bodies() == 2 and body.name() == "body"
    assert body.default_mass() == pytest.approx(mass)
    bb_lo = np.min([c - s / 2 for c, s in boxes], axis=0)
    bb_hi = np.max([c + s / 2 for c, s in boxes], axis=0)
    np.testing.assert_allclose(bb_lo, lo, atol=1e-12)
    np.testing.assert_allclose(bb_hi, hi, atol=1e-12)
    # Every collision box is also seen by the cameras, with a texture for stereo matching.
    assert len(visuals) >= len(boxes)
    text = (MODELS / file).read_text()
    assert text.count("package://lbdrake/textures/speckle.png") >= len(boxes)


@pytest.mark.parametrize("file,mass,lo,hi", MODELS_STATED)
def test_agent_inertia_is_its_boxes_at_one_density(file, mass, lo, hi):
    _, _, boxes, _ = _collision_boxes(file)
    vol = np.array([np.prod(s) for _, s in boxes])
    m = mass * vol / vol.sum()
    com = sum(mi * c for mi, (c, _) in zip(m, boxes)) / mass
    inertia = np.zeros((3, 3))
    for mi, (c, s) in zip(m, boxes):
        d = c - com
        inertia += mi / 12 * np.diag([s[1] ** 2 + s[2] ** 2, s[0] ** 2 + s[2] ** 2, s[0] ** 2 + s[1] ** 2])
        inertia += mi * (d @ d * np.eye(3) - np.outer(d, d))
    text = (MODELS / file).read_text().replace("<drake:", "<drake_").replace("</drake:", "</drake_")
    inertial = ET.fromstring(text).find("model/link/inertial")
    np.testing.assert_allclose([float(v) for v in inertial.findtext("pose").split()[:3]], com, atol=5e-6)
    written = {k: float(inertial.findtext(f"inertia/{k}")) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
    expected = {
        "ixx": inertia[0, 0],
        "iyy": inertia[1, 1],
        "izz": inertia[2, 2],
        "ixy": inertia[0, 1],
        "ixz": inertia[0, 2],
        "iyz": inertia[1, 2],
    }
    # Written to 5 decimals; SDF's ixy is the inertia tensor's off-diagonal element.
    assert written == pytest.approx(expected, abs=5e-6)
