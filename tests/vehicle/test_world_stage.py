"""The world stage: any number of agents and objects of any model, each renamed on load; model
files checked (they parse, they are vehicles) before anything is built."""

import pytest
import yaml

from conftest import MODELS, SCENARIOS
from lbdrake.errors import ScenarioError
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate

ORACLE = ["perception_source: oracle", "localization: ground_truth", "policy: onboard"]


def _file(tmp_path, scenario: dict):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({"s": scenario}))
    return p


def test_two_agents_of_the_same_model_each_get_their_own_body(tmp_path):
    # Used to fail with Drake's "already contains a model instance named 'rc_car'".
    second = dict(
        name="rc_car_2",
        model="package://lbdrake/rc_car.sdf",
        path=[[2.5, 0.75], [2.5, -12.0]],
        start_s_m=-7.0,
        speed_mps=2.0,
    )
    p = _file(
        tmp_path,
        dict(
            simulation={"duration_s": 1.0},
            agents=[dict(name="rc_car"), second],
            static_objects=[dict(name="car_a", pose=[-3.0, -1.5, 0.0]), dict(name="car_b", pose=[-3.0, -3.5, 0.0])],
        ),
    )
    result = simulate(load_scenario(p, "s", ORACLE), name="s")
    built = result.built
    assert [v.name for v in built.agents] == ["rc_car", "rc_car_2"]
    assert built.agents[0].body.index() != built.agents[1].body.index()
    names = {built.plant.GetModelInstanceName(built.plant.GetModelInstanceByName(n)) for n in ("car_a", "car_b")}
    assert names == {"car_a", "car_b"}
    # Both agents drive their own paths at their own speeds: after 1 s each moved speed x 1 s.
    for v, speed in zip(built.agents, (2.975, 2.0)):
        t, x = result.series[f"{v.name}_state"]
        assert abs(x[1, -1] - x[1, 0]) == pytest.approx(speed * t[-1], rel=0.05)
    # The summary reports every agent, each with its own minimum gap from the monitor's log.
    records = {r["name"]: r for r in result.outcome.agents}
    tg, gaps = result.series["gaps"]
    for k, name in enumerate(("rc_car", "rc_car_2")):
        assert records[name]["min_gap_m"] == pytest.approx(float(gaps[k].min()))
        assert records[name]["collision"] is False


@pytest.mark.parametrize(
    "field, model, message",
    [
        ("agents[0].model", "package://lbdrake/blind_corner.sdf", 'no link named "body"'),
        ("static_objects[0].model", "package://lbdrake/parking_garage.sdf", 'no link named "body"'),
        ("agents[0].model", "TRUNCATED", "not a loadable"),
        ("world", "NOT_SDF", "not a loadable"),
    ],
)
def test_a_model_that_is_not_a_vehicle_or_does_not_parse_is_named_before_the_build(tmp_path, field, model, message):
    if model == "TRUNCATED":
        text = (MODELS / "rc_car.sdf").read_text()
        (tmp_path / "broken.sdf").write_text(text[: len(text) // 2])
        model = "broken.sdf"  # relative to the scenario file
    elif model == "NOT_SDF":
        (tmp_path / "notes.sdf").write_text("just some notes, not a model\n")
        model = "notes.sdf"
    scenario = dict(static_objects=[dict(name="parked_car")])
    key, sub = field.split(".", 1) if "." in field else (field, None)
    if key == "agents[0]":
        scenario["agents"] = [dict(name="rc_car", model=model)]
    elif key == "static_objects[0]":
        scenario["static_objects"] = [dict(name="parked_car", model=model)]
    else:
        scenario["world"] = model
    p = _file(tmp_path, scenario)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p, "s")
    text = str(e.value)
    assert f"field '{field}'" in text and message in text and "\n" not in text


def test_a_reserved_or_clashing_instance_name_is_rejected(tmp_path):
    p = _file(tmp_path, dict(agents=[dict(name="world_scene")]))
    with pytest.raises(ScenarioError, match=r"field 'agents\[0\].name': duplicate or reserved name 'world_scene'"):
        load_scenario(p, "s")
    p = _file(
        tmp_path, dict(agents=[dict(name="rc_car", foam_block=True)], static_objects=[dict(name="rc_car_foam_block")])
    )
    with pytest.raises(ScenarioError, match=r"static_objects\[0\].name"):
        load_scenario(p, "s")


def test_plain_model_paths_resolve_relative_to_the_scenario_file(tmp_path, monkeypatch):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "my_car.sdf").write_text((MODELS / "parked_car.sdf").read_text())
    p = _file(tmp_path, dict(static_objects=[dict(name="mine", model="models/my_car.sdf")]))
    monkeypatch.chdir(SCENARIOS)  # anywhere but the scenario's folder
    s = load_scenario(p, "s")
    assert s.static_objects[0].model == str(tmp_path / "models" / "my_car.sdf")


@pytest.mark.parametrize(
    "overrides, field, inside",
    [
        # The RC car's front 1.2 m past the corner on a path 0.5 m from it: its body covers the
        # rover's front (the rover's front is 0.5 m before the corner line, x -0.5).
        (
            ["agents[0].path: [[-0.6, 0.75], [-0.6, -12.0]]", "agents[0].start_s_m: 1.0"],
            "agents[0].start_s_m",
            "'rover'",
        ),
        # The rover's front 6.3 m along its path: through the far wall (its face at x 6).
        (["ego.start_s_m: 6.3"], "ego.start_s_m", "far_wall"),
        # A parked car placed on the rover.
        (["static_objects: [{name: parked, pose: [-0.8, 0.0, 0.0]}]"], "ego.start_s_m", "static object 'parked'"),
    ],
)
def test_a_start_inside_something_is_rejected_naming_the_field(overrides, field, inside):
    with pytest.raises(ScenarioError) as e:
        load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3", ORACLE + overrides)
    text = str(e.value)
    assert f"field '{field}'" in text and "starts inside" in text and inside in text and "\n" not in text


def test_one_loaded_checker_judges_each_set_of_starts_on_its_own():
    # A sweep's trials share one loaded checker (the world and models parsed once): the rover's
    # start through the far wall, then the scenario's clear starts, then the wall again: each
    # verdict is that of its own starts, not of the poses the last check left.
    from lbdrake.vehicle.placement import PlacementChecker

    s = load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3", ORACLE)
    vehicles = [("ego", s.ego.name, s.ego.model, s.ego.path)]
    vehicles += [(f"agents[{i}]", a.name, a.model, a.path) for i, a in enumerate(s.agents)]
    checker = PlacementChecker(s.world, vehicles, [])
    starts = [s.ego.start_s_m] + [a.start_s_m for a in s.agents]
    checker.check(starts)
    with pytest.raises(ScenarioError, match=r"field 'ego.start_s_m'.*far_wall"):
        checker.check([6.3] + starts[1:])
    checker.check(starts)
    # The RC car on a path 0.5 m from the corner, its front 1.2 m past it: inside the rover.
    near = vehicles[:1] + [("agents[0]", s.agents[0].name, s.agents[0].model, [[-0.6, 0.75], [-0.6, -12.0]])]
    checker = PlacementChecker(s.world, near, [])
    with pytest.raises(ScenarioError, match=r"field 'agents\[0\].start_s_m': 'rc_car' starts inside 'rover'"):
        checker.check([s.ego.start_s_m, 1.0])
    checker.check([s.ego.start_s_m, -6.0])


def test_a_path_that_leaves_the_world_is_rejected():
    with pytest.raises(
        ScenarioError, match=r"field 'agents\[0\].path': point \[1.75, -80\] of rc_car's path leaves the world"
    ):
        load_scenario(
            SCENARIOS / "blind_corner.yaml", "condition_3", ORACLE + ["agents[0].path: [[1.75, 0.75], [1.75, -80.0]]"]
        )
