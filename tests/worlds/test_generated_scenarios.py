"""Scenarios on generated junctions: world: junction, the scenario's geometry following it."""

import dataclasses as dc

import pytest
import yaml

from lbdrake.errors import ScenarioError
from lbdrake.scenario import dump_scenario, load_scenario
from lbdrake.sim.runner import simulate
from lbdrake.worlds.junction import JunctionConfig, generate

WALKER = {
    "name": "walker",
    "model": "package://lbdrake/pedestrian.sdf",
    "arm": "hidden",
    "start_s_m": -3.0,
    "speed_mps": 1.4,
    "dynamics": {"wheelbase_m": 0.3, "cg_to_front_axle_m": 0.15},
}


def _file(tmp_path, scenario):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({"s": scenario}))
    return p


def test_a_generated_junction_sets_the_paths_approaches_and_camera(tmp_path):
    junction = {"hidden_side": "right", "setback_m": 1.2}
    s = load_scenario(_file(tmp_path, {"world": "junction", "junction": junction, "agents": [WALKER]}), "s")
    g = generate(dc.replace(JunctionConfig(), hidden_side="right", setback_m=1.2))
    assert s.ego.path == g.rover_path
    assert s.agents[0].path == g.agent_paths["hidden"]
    assert [(a.name, a.lane) for a in s.occlusion_approaches] == [
        (a.name, [list(p) for p in a.lane]) for a in g.approaches
    ]
    assert s.infrastructure_camera.position == list(g.camera.position)
    assert s.infrastructure_camera.grid_origin == list(g.grid.origin)
    # Mirrored: the hidden arm is at -y, so the agent starts at y < 0 and crosses to y > 0.
    assert s.agents[0].path[0][1] < 0 and s.agents[0].path[-1][1] > 0


def test_what_the_file_sets_wins_over_the_junction(tmp_path):
    mine = [[0.0, 0.0], [3.0, 0.0]]
    s = load_scenario(
        _file(
            tmp_path,
            {"world": "junction", "ego": {"path": mine}, "infrastructure_camera": {"position": [5.0, -4.0, 2.5]}},
        ),
        "s",
    )
    assert s.ego.path == mine and s.infrastructure_camera.position == [5.0, -4.0, 2.5]


def test_an_arm_needs_a_generated_world_and_must_exist(tmp_path):
    with pytest.raises(ScenarioError, match=r"field 'agents\[0\].arm': only for a generated world"):
        load_scenario(_file(tmp_path, {"agents": [WALKER]}), "s")
    with pytest.raises(ScenarioError, match=r"field 'agents\[0\].arm': 'opposite' is not an arm of this L junction"):
        load_scenario(
            _file(tmp_path, {"world": "junction", "junction": {"kind": "L"}, "agents": [dict(WALKER, arm="opposite")]}),
            "s",
        )


def test_a_bad_junction_is_one_line_naming_the_field(tmp_path):
    with pytest.raises(ScenarioError, match=r"field 'junction.setback_m'") as e:
        load_scenario(_file(tmp_path, {"world": "junction", "junction": {"setback_m": -1.0}}), "s")
    assert "\n" not in str(e.value)


def test_the_resolved_scenario_of_a_generated_world_loads_back_equal(tmp_path):
    s = load_scenario(
        _file(tmp_path, {"world": "junction", "junction": {"kind": "T", "setback_m": 2.0}, "agents": [WALKER]}), "s"
    )
    (tmp_path / "again.yaml").write_text(dump_scenario(s, "s"))
    assert load_scenario(tmp_path / "again.yaml", "s") == s


def test_a_pedestrian_on_the_right_hidden_arm_of_an_x_junction_is_stopped_for(tmp_path):
    junction = {
        "hidden_side": "right",
        "setback_m": 1.2,
        "kind": "X",
        "far_wall": False,
        "occluded_corners": ["inside", "outside", "far_inside", "far_outside"],
    }
    s = load_scenario(
        _file(
            tmp_path,
            {
                "world": "junction",
                "junction": junction,
                "agents": [WALKER],
                "policy": "connected",
                "perception_source": "oracle",
                "localization": "ground_truth",
                "simulation": {"duration_s": 4.0},
            },
        ),
        "s",
    )
    o = simulate(s, name="s").outcome
    assert not o.collision and o.brake_cause == "walker"
    # Connected: the pole camera sees the hidden lane from the start.
    assert o.threat_first_observable_s == 0.0
