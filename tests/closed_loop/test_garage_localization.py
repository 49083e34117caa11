"""Closed loop in the car park: the rover drives on its EKF estimate (IMU + ndt_icp scan matching
against the prior map, GNSS only outside) and meets the README's localization goals."""

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.estimation.ekf import EkfInnovation
from lbdrake.estimation.scan_matcher import MatcherDiagnostics
from lbdrake.evaluation.localization import errors, outage_mask, stats
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate

GARAGE = SCENARIOS / "parking_garage.yaml"
# README, Localization, "Car park drive": the design goals of the car park drive on ndt_icp.
GOAL_HORIZONTAL_RMSE_M = 0.05
GOAL_HEADING_RMSE_DEG = 0.3
# The path's first corner: the aisle ends at x = 34 m and the rover turns round.
AISLE_END_X_M = 34.0
TURNING_DEG_S = 5.0
START_S_M, DURATION_S = 20.0, 20.0  # from 2 m before the entrance (x = 0), 40 m at 2 m/s


@pytest.fixture(scope="module")
def garage_run():
    s = load_scenario(GARAGE, "garage_drive", [f"ego.start_s_m: {START_S_M}", f"simulation.duration_s: {DURATION_S}"])
    assert s.localization == "ekf" and s.scan_matcher.method == "ndt_icp"  # what the goals are for
    return s, simulate(s, name="garage_drive")


def test_garage_drive_on_the_ekf_meets_the_readme_accuracy_goals(garage_run):
    s, result = garage_run
    o = result.outcome
    assert not o.collision
    t, est, truth, e = errors(result.series)
    inside = outage_mask(truth, s.gnss.zones)
    # The drive is in the car park (GNSS outage) after its first 2 m at 2 m/s: most of the samples.
    assert inside.mean() > 1 - 2.0 / DURATION_S
    assert truth[0].max() > AISLE_END_X_M  # it reached the turn at the aisle's end
    for label, mask in (("whole drive", None), ("GNSS outage", inside)):
        st = stats(label, e, mask)
        assert st.horizontal_rmse_m <= GOAL_HORIZONTAL_RMSE_M, f"{label}: {st.horizontal_rmse_m:.3f} m"
        assert st.heading.RMSE <= GOAL_HEADING_RMSE_DEG, f"{label}: {st.heading.RMSE:.3f} deg"
    # The run's summary reports the same figure.
    assert o.localization_rmse_m == pytest.approx(stats("all", e).horizontal_rmse_m)


def test_garage_drive_uses_nearly_every_scan_match(garage_run):
    s, result = garage_run
    ti, inn_series = result.series["ekf_innovation"]
    inn = EkfInnovation(inn_series)
    diag = MatcherDiagnostics(result.series["scan_match_diagnostics"][1][:, -1])
    accepted, gated = inn.scan_accepted[-1], inn.scan_gated[-1]
    # Every revolution of the lidar is matched: one scan per 1 / rotation rate (the first ends
    # one period in).
    rate = result.built.lidars[0].spec.rotation_rate_hz
    matched = diag.accepted_count + diag.rejected_count
    assert abs(matched - DURATION_S * rate) <= 1
    # The map is the world's own surfaces and the guess the EKF's prediction: a gross failure
    # (a jump beyond the gates, fitness below min_fitness) would be a defect, not noise.
    assert diag.rejected_count == 0
    assert accepted + gated == diag.accepted_count  # the EKF saw every accepted match
    # On the straight the EKF's 0.999 Mahalanobis gate should reject about 1 in 1000 consistent
    # matches (~0.2 here): at most one. Only the turn at the aisle's end may lose more: "turning"
    # is a yaw rate above 5 deg/s (a 23 m radius at 2 m/s; the path's only curves are its corners).
    tt, truth = result.series["truth_pose"]
    turning = np.abs(np.degrees(np.gradient(np.unwrap(truth[5]), tt))) > TURNING_DEG_S
    gated_at = np.flatnonzero(np.diff(inn.scan_gated) > 0) + 1
    on_straight = ~turning[np.searchsorted(tt, ti[gated_at]).clip(0, len(tt) - 1)]
    assert np.count_nonzero(on_straight) <= 1, f"gated on the straight at t = {ti[gated_at[on_straight]]}"
    # Mostly accepted: every scan but those of the turn's share of the drive (and that one).
    assert accepted >= (1 - turning.mean()) * matched - 1, f"{accepted:.0f} of {matched:.0f} matches used"
    # The run's summary reports the same counts.
    o = result.outcome
    assert (o.scan_matches_accepted, o.scan_matches_gated, o.scan_matches_rejected) == (
        accepted,
        gated,
        diag.rejected_count,
    )
