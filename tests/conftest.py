import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DIAGRAMS = REPO / "diagrams"  # the production scenarios (only tests about them read these)
# Test-only copies of the scenarios: editing diagrams/ cannot silently change what a test checks.
SCENARIOS = REPO / "tests" / "scenarios"
MODELS = REPO / "models"


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


def chromium_path():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


# The heaviest test files, heaviest first (CPU seconds measured on the 2-core machine; the rest
# follow in collection order). With ``--dist loadfile --no-loadscope-reorder`` (pyproject.toml)
# each worker takes the next whole file as it frees up, so the long files start early and the
# last minutes are many short files that keep both workers busy. (xdist's default order, by
# number of tests, started the car-park drive, one test of over a minute, last.)
HEAVY_FIRST = [
    "closed_loop/test_blind_corner_oracle.py",
    "models/test_sdf_models.py",
    "closed_loop/test_garage_localization.py",
    "closed_loop/test_connected_policies.py",
    "closed_loop/test_sensor_faults.py",
    "evaluation/test_sweep.py",
    "evaluation/test_safe_speed_validation.py",
    "models/test_family_scenarios_run.py",
    "evaluation/test_localize_bag.py",
    "test_scenario.py",
    "docs/test_tutorial.py",
    "evaluation/test_family.py",
    "analysis/test_safe_speed.py",
    "viz/test_meshcat_private.py",
    "evaluation/test_dask_cluster.py",
    "evaluation/test_trials.py",
    "closed_loop/test_blind_corner_sensors.py",
    "sim/test_runner.py",
    "test_bad_input.py",
    "evaluation/test_result_rows.py",
    "perception/test_camera_calibration_grid.py",
    "evaluation/test_evo_agreement.py",
    "closed_loop/test_detector_pipeline.py",
    "sensors/test_imu.py",
    "closed_loop/test_link_faults.py",
    "io/test_ros_bag.py",
    "perception/test_camera_calibration.py",
    "test_paths.py",
]


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}

    def file_rank(item):
        try:
            return rank.get(item.path.relative_to(REPO / "tests").as_posix(), len(rank))
        except ValueError:  # a test outside tests/
            return len(rank)

    items.sort(key=file_rank)  # stable: the order within a file and among the rest is kept
