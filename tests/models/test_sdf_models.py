"""Every SDF parses into the models and bodies it declares, with physically valid inertias that
match its collision box where it is one; the vehicles the builder makes have the SDFs' sizes; every
scenario in diagrams/ (the production files) builds and runs a short horizon."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from conftest import DIAGRAMS, MODELS
from lbdrake.builder import build
from lbdrake.paths import add_lbdrake_package
from lbdrake.scenario import Scenario, load_scenario, scenario_names
from lbdrake.sensors.lidar import MountConfig
from lbdrake.sim.runner import simulate

SDFS = sorted(MODELS.glob("*.sdf"))
SCENARIOS = [(f, n) for f in sorted(DIAGRAMS.glob("*.yaml")) for n in scenario_names(f)]


def _runs():
    """The scenarios the build-and-run test runs: every one, except that of the scenario
    family's cases that differ only in their policy one runs (an onboard one where there is:
    the pole camera's calibration on the generated worlds is tested in tests/perception, the
    connected policies in closed loop in tests/closed_loop and tests/evaluation/test_family.py);
    every case loads (below)."""
    from lbdrake.evaluation.family import CASES, FAMILY_FILE

    policy = {c.name: c.policy for c in CASES}
    groups = {}
    for f, n in SCENARIOS:
        key = (f, n[: -len(policy[n]) - 1]) if f.name == FAMILY_FILE and n in policy else (f, n)
        groups.setdefault(key, []).append((f, n))
    return [min(g, key=lambda fn: policy.get(fn[1], "").startswith("connected")) for g in groups.values()]


@pytest.mark.parametrize("file,name", SCENARIOS, ids=lambda x: getattr(x, "stem", x))
def test_every_scenario_loads(file, name):
    assert load_scenario(file, name).ego.cruise_speed_mps >= 0


def _model(sdf):
    # Drake's extension elements (<drake:...>) use a prefix the files do not declare.
    text = sdf.read_text().replace("<drake:", "<drake_").replace("</drake:", "</drake_")
    return ET.fromstring(text).find("model")


def _floats(text):
    return [float(x) for x in text.split()]


def _box(link, kind="collision"):
    """(pose xyz, size) of a link's only box of that kind, or None."""
    boxes = [(e.find("pose"), e.find("geometry/box/size")) for e in link.findall(kind)]
    if len(boxes) != 1 or boxes[0][1] is None:
        return None
    pose, size = boxes[0]
    return np.array(_floats(pose.text)[:3] if pose is not None else [0.0, 0.0, 0.0]), np.array(_floats(size.text))


def _link(sdf, name="body"):
    return next(k for k in _model(sdf).findall("link") if k.get("name") == name)


@pytest.mark.parametrize("sdf", SDFS, ids=lambda p: p.name)
def test_sdf_parses(sdf):
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    (instance,) = parser.AddModels(str(sdf))
    plant.Finalize()
    assert plant.num_bodies() > 1
    assert plant.GetModelInstanceName(instance)
    # The model and its bodies are the ones the file declares, with the declared masses and a
    # physically valid spatial inertia (positive mass, triangle inequality of the moments).
    model = _model(sdf)
    assert plant.GetModelInstanceName(instance) == model.get("name")
    links = {k.get("name"): k for k in model.findall("link")}
    assert sorted(plant.get_body(i).name() for i in plant.GetBodyIndices(instance)) == sorted(links)
    ctx = plant.CreateDefaultContext()
    for name, link in links.items():
        body = plant.GetBodyByName(name, instance)
        mass = link.find("inertial/mass")
        if mass is not None:
            assert body.default_mass() == pytest.approx(float(mass.text))
        assert body.CalcSpatialInertiaInBodyFrame(ctx).IsPhysicallyValid()


# Single-box bodies whose hand-written inertia must be the solid box's, m (b^2 + c^2) / 12 about
# each axis, to the digits the file prints.
BOX_BODIES = [
    ("rover.sdf", "body"),
    ("rc_car.sdf", "body"),
    ("rc_car_foam_block.sdf", "foam"),
    pytest.param(
        "moving_obstacle.sdf",
        "body",
        marks=pytest.mark.xfail(
            strict=True, reason="inertia written for a 1.0 m tall box; its collision box is 0.96 m"
        ),
    ),
]


@pytest.mark.parametrize("file,link_name", BOX_BODIES)
def test_inertia_of_a_box_body_is_the_solid_box_s(file, link_name):
    link = _link(MODELS / file, link_name)
    centre, size = _box(link)
    inertial_pose = _floats(link.find("inertial/pose").text)[:3]
    np.testing.assert_allclose(inertial_pose, centre)  # the centre of mass is the box's
    m = float(link.find("inertial/mass").text)
    w2 = size**2
    solid = m / 12 * np.array([w2[1] + w2[2], w2[0] + w2[2], w2[0] + w2[1]])
    for axis, expected in zip(("ixx", "iyy", "izz"), solid):
        text = link.find(f"inertial/inertia/{axis}").text.strip()
        decimals = len(text.split(".")[1]) if "." in text else 0
        assert float(text) == pytest.approx(expected, abs=0.5 * 10**-decimals + 1e-12), axis


def test_package_uri_resolves():
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    parser.AddModels(url="package://lbdrake/rover.sdf")
    plant.Finalize()
    assert plant.HasBodyNamed("body")
    # The package's rover is models/rover.sdf.
    assert plant.GetBodyByName("body").default_mass() == float(_link(MODELS / "rover.sdf").find("inertial/mass").text)


def test_rover_and_rc_car_sizes_follow_seed_003():
    built = build(Scenario())
    assert 2 * built.ego.half_length == pytest.approx(0.6, abs=0.01)
    assert 2 * built.ego.half_width == pytest.approx(0.45, abs=0.01)
    assert built.plant.GetBodyByName("body", built.ego.instance).default_mass() == pytest.approx(20.0)
    rc = built.agents[0]
    assert (2 * rc.half_length, 2 * rc.half_width) == pytest.approx((0.45, 0.2), abs=0.01)
    # Those are the SDFs' collision boxes, centred on the body origin, and their tops are the
    # heights the lidar tests use: the rover 0.45 m, the RC car's roof 0.15 m (seed 003 §2.1.2),
    # its foam block 0.35 m.
    for vehicle, file in ((built.ego, "rover.sdf"), (rc, "rc_car.sdf")):
        centre, size = _box(_link(MODELS / file))
        assert centre[:2] == pytest.approx([0.0, 0.0])
        # (The builder measures its surface samples, set a factor 0.999 inside the surface.)
        assert (vehicle.half_length, vehicle.half_width) == pytest.approx(tuple(0.999 * size[:2] / 2), abs=1e-6)
    tops = {}
    for file, name in (("rover.sdf", "body"), ("rc_car.sdf", "body"), ("rc_car_foam_block.sdf", "foam")):
        centre, size = _box(_link(MODELS / file, name))
        tops[file] = centre[2] + size[2] / 2
    assert tops == pytest.approx({"rover.sdf": 0.45, "rc_car.sdf": 0.15, "rc_car_foam_block.sdf": 0.35})
    # The rover's lidar_mount frame is the scenario's default lidar mount.
    mount = next(f for f in _model(MODELS / "rover.sdf").findall("frame") if f.get("name") == "lidar_mount")
    assert _floats(mount.find("pose").text) == pytest.approx([*MountConfig().xyz, *MountConfig().rpy_deg])


def run_short(file, name):
    """Loads, builds and runs a production scenario for 0.3 s: it must run without collision."""
    # The production scenario files themselves: every one loads, builds and runs.
    scenario = load_scenario(file, name, ["simulation.duration_s: 0.3"])
    result = simulate(scenario, name=name)
    assert result.outcome.sim_time_s == pytest.approx(0.3)
    assert result.outcome.collision is False
    assert result.outcome.scenario == name and result.outcome.end_reason


# The family's runs are in test_family_scenarios_run.py: a file of their own, so that the two
# test workers (which take whole files) share them.
@pytest.mark.parametrize(
    "file,name", [fn for fn in _runs() if fn[0].name != "scenario_family.yaml"], ids=lambda x: getattr(x, "stem", x)
)
def test_scenario_builds_and_runs_short(file, name):
    run_short(file, name)
