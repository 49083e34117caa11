"""The fault timeline's fields (lbdrake/faults/timeline.py): each bad value is refused with one line
naming the file, the scenario and faults[i].field; good ones load."""

import pytest

from conftest import SCENARIOS
from lbdrake.errors import ScenarioError
from lbdrake.faults.timeline import KINDS, UNTIL_THE_END_S, merged
from lbdrake.scenario import load_scenario

FILE = SCENARIOS / "blind_corner.yaml"


def _load(*faults):
    return load_scenario(FILE, "condition_2", ["faults: [" + ", ".join(faults) + "]"])


BAD = [
    ("{target: radar, kind: blackout}", "faults[0].target"),
    ("{target: gnss, kind: freeze}", "faults[0].kind"),
    ("{target: lidar, kind: blackout, start_s: -1}", "faults[0].start_s"),
    ("{target: lidar, kind: blackout, start_s: 2, end_s: 1}", "faults[0].end_s"),
    ("{target: lidar, kind: blackout, end_s: .nan}", "faults[0].end_s"),
    ("{target: lidar, kind: degraded_rate}", "faults[0].factor"),  # the default 1 passes all
    ("{target: lidar, kind: degraded_rate, factor: 2.5}", "faults[0].factor"),
    ("{target: lidar, kind: degraded_rate, factor: 1000}", "faults[0].factor"),
    ("{target: imu, kind: noise_burst, factor: 0.5}", "faults[0].factor"),
    ("{target: imu, kind: noise_burst, factor: .nan}", "faults[0].factor"),
    ("{target: imu, kind: noise_burst, factor: .inf}", "faults[0].factor"),
    ("{target: lidar, kind: freeze, factor: 3}", "faults[0].factor"),
    ("{target: imu, kind: bias_step}", "faults[0].bias"),  # zero changes nothing
    ("{target: imu, kind: bias_step, bias: [0.1, 0, 0]}", "faults[0].bias"),
    ("{target: imu, kind: bias_step, bias: [50, 0, 0, 0, 0, 0]}", "faults[0].bias"),
    ("{target: imu, kind: bias_step, bias: [0, 0, 0, 0, 0, 5]}", "faults[0].bias"),
    ("{target: imu, kind: bias_step, bias: [.nan, 0, 0, 0, 0, 0]}", "faults[0].bias[0]"),
    ("{target: imu, kind: blackout, bias: [0, 0, 0, 0, 0, 0.1]}", "faults[0].bias"),
]


@pytest.mark.parametrize("fault, field", BAD)
def test_a_bad_fault_field_is_refused_naming_it(fault, field):
    with pytest.raises(ScenarioError) as e:
        _load(fault)
    msg = str(e.value)
    assert f"field '{field}'" in msg and "condition_2" in msg and str(FILE) in msg and "\n" not in msg


def test_the_second_fault_is_named_by_its_index():
    with pytest.raises(ScenarioError, match=r"field 'faults\[1\]\.factor'"):
        _load("{target: lidar, kind: freeze}", "{target: imu, kind: noise_burst, factor: 1}")


def test_good_faults_load_with_their_fields():
    s = _load(
        "{target: lidar, kind: degraded_rate, factor: 3, start_s: 1.0, end_s: 2.0}",
        "{target: imu, kind: bias_step, start_s: 0.5, bias: [0.2, 0, 0, 0, 0, -0.01]}",
        "{target: imu, kind: noise_burst, factor: 10}",
    )
    lidar, bias, noise = s.faults
    assert (lidar.factor, lidar.start_s, lidar.end_s) == (3.0, 1.0, 2.0)
    assert bias.bias == [0.2, 0, 0, 0, 0, -0.01] and bias.end_s == UNTIL_THE_END_S
    assert noise.factor == 10.0


def test_every_target_has_a_blackout_or_outage():
    assert all({"blackout", "outage"} & set(kinds) for kinds in KINDS.values())


def test_merged_joins_windows_that_overlap_or_touch():
    assert merged([(3.0, 4.0), (0.0, 1.0), (0.5, 2.0), (2.0, 2.5)]) == ((0.0, 2.5), (3.0, 4.0))
