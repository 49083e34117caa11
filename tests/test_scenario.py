"""Scenario files: loading, overrides, and clear one-line errors for bad input."""

import subprocess
import sys

import pytest

from conftest import DIAGRAMS, REPO
from lbdrake.scenario import ScenarioError, apply_override, load_scenario

FILE = DIAGRAMS / "blind_corner.yaml"


def test_conditions_follow_seed_003_table_2():
    starts = {n: (load_scenario(FILE, n).ego.start_s_m, load_scenario(FILE, n).agents[0].start_s_m)
              for n in ("condition_1", "condition_2", "condition_3")}
    assert starts == {"condition_1": (-1.0, -4.5), "condition_2": (-1.0, -3.0), "condition_3": (-0.5, -4.5)}
    s = load_scenario(FILE, "condition_1")
    assert s.ego.cruise_speed_mps == pytest.approx(1.2)
    assert s.agents[0].speed_mps == pytest.approx(2.975)      # seed 003 table 1
    assert s.policy == "onboard" and s.perception_source == "sensors" and s.localization == "ekf"
    assert s.occlusion_approaches[0].lane[0] == [1.75, 0.0]


def test_overrides_apply_in_order_and_keep_other_fields():
    s = load_scenario(FILE, "condition_3", ["policy: connected", "ego.cruise_speed_mps: 2.0",
                                            "agents[0].speed_mps: 3.5", "ego: {start_s_m: -0.7}"])
    assert s.policy == "connected"
    assert s.ego.cruise_speed_mps == 2.0 and s.ego.start_s_m == -0.7
    assert s.agents[0].speed_mps == 3.5 and s.agents[0].start_s_m == -4.5


@pytest.mark.parametrize("override,field", [
    ("polcy: onboard", "polcy"),
    ("ego.cruise_sped_mps: 1", "ego.cruise_sped_mps"),
    ("friction_mu: wet", "friction_mu"),
    ("friction_mu: 0", "friction_mu"),
    ("friction_mu: -0.5", "friction_mu"),
    ("ego.cruise_speed_mps: -1", "ego.cruise_speed_mps"),
    ("agents[0].speed_mps: -2", "agents[0].speed_mps"),
    ("oracle.onboard_rate_hz: 0", "oracle.onboard_rate_hz"),
    ("infrastructure_camera.rate_hz: -30", "infrastructure_camera.rate_hz"),
    ("policy: psychic", "policy"),
    ("ego.model: package://lbdrake/no_such_rover.sdf", "ego.model"),
    ("seed: 1.5", "seed"),
])
def test_bad_values_name_file_scenario_and_field(override, field):
    with pytest.raises(ScenarioError) as e:
        load_scenario(FILE, "condition_1", [override])
    msg = str(e.value)
    assert str(FILE) in msg and "'condition_1'" in msg and f"'{field}'" in msg
    assert "\n" not in msg


def test_unknown_scenario_lists_the_available_ones():
    with pytest.raises(ScenarioError, match="unknown scenario 'condition_4'.*condition_1"):
        load_scenario(FILE, "condition_4")


def test_unknown_key_in_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("mine:\n  ego:\n    cruise_speed: 1.0\n")
    with pytest.raises(ScenarioError, match=r"bad.yaml: scenario 'mine': unknown field 'ego.cruise_speed' "
                                            r"\(did you mean 'cruise_speed_mps'\?\)"):
        load_scenario(f, "mine")


def test_apply_override_rejects_non_mapping():
    from lbdrake.scenario import Scenario
    with pytest.raises(ScenarioError):
        apply_override(Scenario(), "just text")


@pytest.mark.parametrize("args,needle", [
    (["--scenario", "nope"], "unknown scenario 'nope'"),
    (["--scenario", "condition_1", "--set", "friction_mu: 0"], "'friction_mu'"),
    (["--scenario", "condition_1", "--set", "ego.dynamics.max_decel_mps2: -3"], "'ego.dynamics.max_decel_mps2'"),
    (["--scenario", "condition_1", "--set", "agents[0].model: missing.sdf"], "'agents[0].model'"),
])
def test_cli_bad_input_exits_nonzero_with_one_line(args, needle, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lbdrake.cli", "run", str(FILE), *args,
                           "--out", str(tmp_path)], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr
    assert str(FILE) in lines[0]
