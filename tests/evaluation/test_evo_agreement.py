"""evo and lbdrake agree: evo's APE (translation part, unaligned) on the truth.tum / estimate.tum
that ``eval-localization`` writes, read and time-associated by evo, has the RMSE lbdrake's table
reports, per axis and horizontally, over the whole drive and inside the GNSS outage."""

import copy

import numpy as np
import pytest
from evo import main_ape
from evo.core import sync
from evo.core.metrics import PoseRelation
from evo.core.trajectory import Plane
from evo.tools import file_interface

from conftest import SCENARIOS
from lbdrake.evaluation.localization import AXES, evaluate, outage_mask
from lbdrake.scenario import load_scenario

GARAGE = SCENARIOS / "parking_garage.yaml"
# A short car-park drive: from 2 m before the entrance (x = 0), 8 m at 2 m/s, so it has GNSS
# samples and GNSS-outage samples.
OVERRIDES = ["ego.start_s_m: 20.0", "simulation.duration_s: 4.0"]
MATCHER = "ndt_icp"
TOL_M = 1e-6  # the TUM files hold positions to 1 um
# The plane that leaves out each axis: the axis's RMSE^2 is the 3-D one minus that plane's.
WITHOUT = {"east": Plane.YZ, "north": Plane.XZ, "up": Plane.XY}


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_localization")
    rows = evaluate(GARAGE, "garage_drive", [MATCHER], OVERRIDES, out)
    zones = load_scenario(GARAGE, "garage_drive", OVERRIDES).gnss.zones
    ref = file_interface.read_tum_trajectory_file(out / MATCHER / "truth.tum")
    est = file_interface.read_tum_trajectory_file(out / MATCHER / "estimate.tum")
    return {r.label.removeprefix(f"{MATCHER} "): r for r in rows}, zones, ref, est


def _evo_rmse(ref, est, plane=None) -> float:
    result = main_ape.ape(copy.deepcopy(ref), copy.deepcopy(est), PoseRelation.translation_part, project_to_plane=plane)
    return result.stats["rmse"]


def test_evo_associates_the_same_pairs(evaluated):
    rows, _, ref, est = evaluated
    ref_s, est_s = sync.associate_trajectories(ref, est)  # evo_ape's default: nearest, 10 ms
    assert ref_s.num_poses == est_s.num_poses == ref.num_poses == rows["all"].samples
    np.testing.assert_array_equal(ref_s.timestamps, ref.timestamps)
    np.testing.assert_array_equal(est_s.timestamps, ref.timestamps)


@pytest.mark.parametrize("part", ["all", "GNSS outage"])
def test_evo_ape_rmse_is_the_tables(evaluated, part):
    rows, zones, ref, est = evaluated
    ref, est = sync.associate_trajectories(ref, est)
    if part == "GNSS outage":
        ids = np.flatnonzero(outage_mask(ref.positions_xyz.T, zones))
        ref.reduce_to_ids(ids)
        est.reduce_to_ids(ids)
    row = rows[part]
    assert ref.num_poses == row.samples > 50
    full = _evo_rmse(ref, est)
    assert full == pytest.approx(np.sqrt(sum(row.axes[a].RMSE ** 2 for a in AXES)), abs=TOL_M)
    assert _evo_rmse(ref, est, Plane.XY) == pytest.approx(row.horizontal_rmse_m, abs=TOL_M)
    for a in AXES:
        axis = np.sqrt(full**2 - _evo_rmse(ref, est, WITHOUT[a]) ** 2)
        assert axis == pytest.approx(row.axes[a].RMSE, abs=TOL_M), a
