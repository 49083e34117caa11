"""Scenario files: loading, overrides, clear one-line errors for bad input, the reflectivity
patterns a user writes, the resolved-scenario round trip, and the loader's place in the layers."""

import dataclasses as dc
import subprocess
import sys

import pytest
import yaml

from conftest import DIAGRAMS, REPO, SCENARIOS
from lbdrake.paths import resolve_model_uri
from lbdrake.scenario import Scenario, ScenarioError, apply_override, dump_scenario, load_scenario, scenario_names

PRODUCTION = DIAGRAMS / "blind_corner.yaml"  # only the seed-003 conditions test reads it
FILE = SCENARIOS / "blind_corner.yaml"
DEFAULT_PATTERNS = list(Scenario().surface_reflectivity)


def test_conditions_follow_seed_003_table_2():
    starts = {
        n: (load_scenario(PRODUCTION, n).ego.start_s_m, load_scenario(PRODUCTION, n).agents[0].start_s_m)
        for n in ("condition_1", "condition_2", "condition_3")
    }
    assert starts == {"condition_1": (-1.0, -4.5), "condition_2": (-1.0, -3.0), "condition_3": (-0.5, -4.5)}
    s = load_scenario(PRODUCTION, "condition_1")
    assert s.ego.cruise_speed_mps == pytest.approx(1.2)
    assert s.agents[0].speed_mps == pytest.approx(2.975)  # seed 003 table 1
    assert s.policy == "onboard" and s.perception_source == "sensors" and s.localization == "ekf"
    assert s.occlusion_approaches[0].lane[0] == [1.75, 0.0]


def test_overrides_apply_in_order_and_keep_other_fields():
    base = load_scenario(FILE, "condition_3")
    s = load_scenario(
        FILE,
        "condition_3",
        ["policy: connected", "ego.cruise_speed_mps: 2.0", "agents[0].speed_mps: 3.5", "ego: {start_s_m: -0.7}"],
    )
    assert s.policy == "connected"
    assert s.ego.cruise_speed_mps == 2.0 and s.ego.start_s_m == -0.7
    assert s.agents[0].speed_mps == 3.5 and s.agents[0].start_s_m == -4.5
    # Every field the overrides do not name is the file's.
    expected = dc.replace(
        base,
        policy="connected",
        ego=dc.replace(base.ego, cruise_speed_mps=2.0, start_s_m=-0.7),
        agents=[dc.replace(base.agents[0], speed_mps=3.5)],
    )
    assert s == expected
    # In order: the later of two overrides of one field wins, whichever form each takes.
    assert (
        load_scenario(
            FILE, "condition_3", ["ego.cruise_speed_mps: 2.0", "ego: {cruise_speed_mps: 1.5}"]
        ).ego.cruise_speed_mps
        == 1.5
    )
    assert (
        load_scenario(
            FILE, "condition_3", ["ego: {cruise_speed_mps: 1.5}", "ego.cruise_speed_mps: 2.0"]
        ).ego.cruise_speed_mps
        == 2.0
    )


@pytest.mark.parametrize(
    "override,field",
    [
        ("polcy: onboard", "polcy"),
        ("ego.cruise_sped_mps: 1", "ego.cruise_sped_mps"),
        ("friction_mu: wet", "friction_mu"),
        ("friction_mu: 0", "friction_mu"),
        ("friction_mu: -0.5", "friction_mu"),
        ("friction_mu: 2.5", "friction_mu"),
        ("seed: -1", "seed"),
        ("world: package://lbdrake/no_such_world.sdf", "world"),
        ("ego.cruise_speed_mps: -1", "ego.cruise_speed_mps"),
        ("ego.path: [[0, 0], [0, 0]]", "ego.path"),
        ("ego.dynamics.cg_to_front_axle_m: 0.5", "ego.dynamics.cg_to_front_axle_m"),
        ("ego.lidars: []", "ego.lidars"),
        ("ego.imu.rate_hz: 0", "ego.imu.rate_hz"),
        ("agents[0].speed_mps: -2", "agents[0].speed_mps"),
        ("agents[0].name: rover", "agents[0].name"),
        ("agents[0].path: [[1.75, 0.75]]", "agents[0].path"),
        ("static_objects: [{name: rc_car}]", "static_objects[0].name"),
        ("static_objects: [{pose: [1.0, 2.0]}]", "static_objects[0].pose"),
        ("simulation.duration_s: 0", "simulation.duration_s"),
        ("visualization.publish_rate_hz: 0", "visualization.publish_rate_hz"),
        ("oracle.onboard_rate_hz: -1", "oracle.onboard_rate_hz"),
        ("infrastructure_camera.rate_hz: -30", "infrastructure_camera.rate_hz"),
        ("infrastructure_camera.hfov_deg: 180", "infrastructure_camera.hfov_deg"),
        ("infrastructure_camera.width: 0", "infrastructure_camera.width"),
        ("infrastructure_camera.brightness: 0", "infrastructure_camera.brightness"),
        ("infrastructure_camera.noise_sigma: -1", "infrastructure_camera.noise_sigma"),
        ("infrastructure_camera.look_at: [5.45, -4.65, 2.5]", "infrastructure_camera.look_at"),
        ("occlusion_approaches: [{lane: [[1.75, 0.0]]}]", "occlusion_approaches[0].lane"),
        ("policy: psychic", "policy"),
        ("perception_source: telepathy", "perception_source"),
        ("localization: dead_reckoning", "localization"),
        ("ego.model: package://lbdrake/no_such_rover.sdf", "ego.model"),
        ("seed: 1.5", "seed"),
        ('surface_reflectivity: {"*rc_car*": shiny}', "surface_reflectivity.*rc_car*"),
        ('surface_reflectivity: {"*rc_car*": 1.5}', "surface_reflectivity.*rc_car*"),
        ("surface_reflectivity: 0.2", "surface_reflectivity"),
        ("surface_reflectivity: [0.2]", "surface_reflectivity"),
        ("default_reflectivity: -0.1", "default_reflectivity"),
    ],
)
def test_bad_values_name_file_scenario_and_field(override, field):
    with pytest.raises(ScenarioError) as e:
        load_scenario(FILE, "condition_1", [override])
    msg = str(e.value)
    assert str(FILE) in msg and "'condition_1'" in msg and f"'{field}'" in msg
    assert "\n" not in msg


def test_unknown_policy_lists_the_four_policies():
    with pytest.raises(ScenarioError) as e:
        load_scenario(FILE, "condition_1", ["policy: psychic"])
    assert str(e.value).endswith(
        "field 'policy': unknown policy 'psychic' (one of onboard, onboard_cautious, connected, connected_cautious)"
    )


def test_the_junction_check_applies_to_the_connected_policies_only():
    away = "infrastructure_camera.look_at: [20.0, -20.0, 0.0]"
    assert load_scenario(FILE, "condition_1", ["policy: onboard", away]).infrastructure_camera.look_at == [20, -20, 0]
    for policy in ("connected", "connected_cautious"):
        with pytest.raises(ScenarioError, match="field 'infrastructure_camera': .* does not see the junction"):
            load_scenario(FILE, "condition_1", [f"policy: {policy}", away])


def test_unknown_scenario_lists_the_available_ones():
    with pytest.raises(ScenarioError, match="unknown scenario 'condition_4'.*condition_1"):
        load_scenario(FILE, "condition_4")


def test_unknown_key_in_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("mine:\n  ego:\n    cruise_speed: 1.0\n")
    with pytest.raises(
        ScenarioError,
        match=r"bad.yaml: scenario 'mine': unknown field 'ego.cruise_speed' "
        r"\(did you mean 'cruise_speed_mps'\?\)",
    ):
        load_scenario(f, "mine")


def test_apply_override_rejects_non_mapping():
    with pytest.raises(ScenarioError, match=r"^override: expected 'field: value'$"):
        apply_override(Scenario(), "just text")


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--scenario", "condition_1", "--set", "friction_mu: 0"], "'friction_mu'"),
        (["--scenario", "condition_1", "--set", "ego.dynamics.max_decel_mps2: -3"], "'ego.dynamics.max_decel_mps2'"),
        (["--scenario", "condition_1", "--set", "agents[0].model: missing.sdf"], "'agents[0].model'"),
        (
            ["--scenario", "condition_1", "--set", 'surface_reflectivity: {"*rc_car*": shiny}'],
            "field 'surface_reflectivity.*rc_car*': expected a number, got 'shiny'",
        ),
        (
            ["--scenario", "condition_1", "--set", "surface_reflectivity: 0.2"],
            "field 'surface_reflectivity': expected a mapping",
        ),
    ],
)
def test_cli_bad_input_exits_nonzero_with_one_line(args, needle, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "lbdrake.cli", "run", str(FILE), *args, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr
    assert str(FILE) in lines[0]


# --- surface_reflectivity: the patterns a user writes are searched first ------------------------


def test_reflectivity_patterns_from_a_file_come_first_in_the_order_written(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text('mine:\n  surface_reflectivity:\n    "rc_car::*": 0.2\n    "*": 0.9\n    "*far_wall*": 0.1\n')
    table = load_scenario(f, "mine").surface_reflectivity
    assert list(table) == ["rc_car::*", "*", "*far_wall*", "*rc_car*", "*camera_pole*"]
    assert table == {**Scenario().surface_reflectivity, "rc_car::*": 0.2, "*": 0.9, "*far_wall*": 0.1}


def test_reflectivity_set_overrides_come_first_the_latest_before_the_earlier():
    s = load_scenario(FILE, "condition_1", ['surface_reflectivity: {"*rc_car*": 0.2}'])
    assert s.surface_reflectivity == {**Scenario().surface_reflectivity, "*rc_car*": 0.2}
    s = load_scenario(
        FILE,
        "condition_1",
        [
            'surface_reflectivity: {"a*": 0.1}',
            'surface_reflectivity: {"b*": 0.2}',
            "surface_reflectivity.*far_wall*: 0.3",
        ],
    )
    assert list(s.surface_reflectivity) == ["*far_wall*", "b*", "a*", "*rc_car*", "*camera_pole*"]
    assert s.surface_reflectivity["*far_wall*"] == 0.3


# --- the resolved scenario: dump_scenario, then load_scenario gives it back --------------------


def _all_scenarios():
    return [
        pytest.param(f, n, id=f"{f.parent.name}/{f.stem}/{n}")
        for folder in (SCENARIOS, DIAGRAMS)
        for f in sorted(folder.glob("*.yaml"))
        for n in scenario_names(f)
    ]


def _round_trip(tmp_path, s: Scenario, name: str) -> tuple[Scenario, dict]:
    text = dump_scenario(s, name)
    f = tmp_path / "run" / "scenario.yaml"
    f.parent.mkdir(exist_ok=True)
    f.write_text(text)
    return load_scenario(f, name), yaml.safe_load(text)


@pytest.mark.parametrize("filename,name", _all_scenarios())
def test_dumped_scenario_loads_back_equal(tmp_path, filename, name):
    original = load_scenario(filename, name)
    loaded, document = _round_trip(tmp_path, original, name)
    assert loaded == original
    assert list(loaded.surface_reflectivity) == list(original.surface_reflectivity)
    # One scenario at the root, every field written (no default left for the loader to fill in).
    assert list(document) == [name]
    assert set(document[name]) == {f.name for f in dc.fields(Scenario)}


def test_dumped_scenario_with_overrides_keeps_values_and_pattern_order(tmp_path):
    overrides = [
        "policy: connected_cautious",
        "friction_mu: 0.30000000000000004",
        "ego.start_s_m: -0.7",
        "simulation.plant_time_step_s: 1.0e-7",
        "agents[0].speed_mps: 2.9749999999999996",
        'surface_reflectivity: {"rc_car*": 0.2, "*": 0.45}',
        "v2i.loss: 0.1",
        "static_objects: [{name: parked, pose: [-8.0, -3.5, 12.5]}]",
    ]
    original = load_scenario(FILE, "condition_2", overrides)
    loaded, _ = _round_trip(tmp_path, original, "condition_2_resolved")
    assert loaded == original
    assert loaded.friction_mu == 0.30000000000000004 and loaded.simulation.plant_time_step_s == 1e-7
    # Sorted (as yaml_dump_typed writes a mapping), '*' would come first and take every geometry.
    assert list(loaded.surface_reflectivity) == ["rc_car*", "*"] + DEFAULT_PATTERNS
    assert loaded != load_scenario(FILE, "condition_2")


def test_a_scenario_without_a_default_pattern_cannot_be_dumped():
    # The loader merges the defaults into a file's mapping, so such a file would not load back equal.
    s = dc.replace(Scenario(), surface_reflectivity={"*rc_car*": 0.8, "*far_wall*": 0.6})
    with pytest.raises(ValueError, match=r"lacks the default pattern\(s\) \*camera_pole\*"):
        dump_scenario(s, "x")


def test_dumped_relative_model_paths_name_the_same_files_from_elsewhere(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    original = load_scenario(
        FILE, "parked_car_occluder", ["world: models/blind_corner.sdf", "agents[0].model: models/rc_car.sdf"]
    )
    text = dump_scenario(original, "resolved")
    monkeypatch.chdir(tmp_path)  # where the run folder is read, not where it was written
    f = tmp_path / "scenario.yaml"
    f.write_text(text)
    loaded = load_scenario(f, "resolved")
    for uri, was in [(loaded.world, original.world), (loaded.agents[0].model, original.agents[0].model)]:
        assert resolve_model_uri(uri) == REPO / was
    assert loaded.ego.model == original.ego.model == "package://lbdrake/rover.sdf"
    assert loaded.static_objects[0].model == original.static_objects[0].model
    assert (
        dc.replace(loaded, world=original.world, agents=[dc.replace(loaded.agents[0], model=original.agents[0].model)])
        == original
    )


# --- layers: configs next to their blocks (tests/test_architecture.py checks the imports) -------


def test_the_camera_config_lives_with_its_blocks():
    # The sensor's config next to the sensor; the infrastructure's (sensor + detector) next to
    # the detector, so that sensors never import perception.
    import lbdrake.scenario
    from lbdrake.perception import camera_detector
    from lbdrake.sensors import infrastructure_camera

    assert lbdrake.scenario.InfrastructureCameraConfig is camera_detector.InfrastructureCameraConfig
    assert issubclass(camera_detector.InfrastructureCameraConfig, infrastructure_camera.PoleCameraConfig)
    assert type(Scenario().infrastructure_camera) is camera_detector.InfrastructureCameraConfig
