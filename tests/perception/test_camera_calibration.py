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
