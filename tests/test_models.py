"""Every SDF parses; every scenario in diagrams/ builds and runs a short horizon."""

import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from conftest import DIAGRAMS, MODELS
from lbdrake.paths import add_lbdrake_package
from lbdrake.scenario import load_scenario, scenario_names
from lbdrake.sim.runner import simulate

SDFS = sorted(MODELS.glob("*.sdf"))
SCENARIOS = [(f, n) for f in sorted(DIAGRAMS.glob("*.yaml")) for n in scenario_names(f)]


@pytest.mark.parametrize("sdf", SDFS, ids=lambda p: p.name)
def test_sdf_parses(sdf):
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    (instance,) = parser.AddModels(str(sdf))
    plant.Finalize()
    assert plant.num_bodies() > 1
    assert plant.GetModelInstanceName(instance)


def test_package_uri_resolves():
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    parser.AddModels(url="package://lbdrake/rover.sdf")
    plant.Finalize()
    assert plant.HasBodyNamed("body")


def test_rover_and_rc_car_sizes_follow_seed_003():
    import numpy as np
    from lbdrake.builder import build
    from lbdrake.scenario import Scenario
    built = build(Scenario())
    assert 2 * built.ego.half_length == pytest.approx(0.6, abs=0.01)
    assert 2 * built.ego.half_width == pytest.approx(0.45, abs=0.01)
    assert built.plant.GetBodyByName("body", built.ego.instance).default_mass() == pytest.approx(20.0)
    rc = built.agents[0]
    assert (2 * rc.half_length, 2 * rc.half_width) == pytest.approx((0.45, 0.2), abs=0.01)


@pytest.mark.parametrize("file,name", SCENARIOS, ids=lambda x: getattr(x, "stem", x))
def test_scenario_builds_and_runs_short(file, name):
    scenario = load_scenario(file, name, ["simulation.duration_s: 0.3"])
    result = simulate(scenario, name=name)
    assert result.outcome.sim_time_s == pytest.approx(0.3)
    assert result.outcome.collision is False
