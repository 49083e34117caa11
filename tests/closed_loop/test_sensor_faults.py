"""Sensor faults in closed loop (lbdrake/faults): each target's fault takes effect where its
output enters the diagram, its readers are not told, and the outcome says when the data showed
it. Localization faults on seed 003's condition 2 (the rover drives through at 1.2 m/s) on the
oracle reference with the EKF; the stereo camera on the sensor stack; the pole camera over the
link on condition 3. Short runs (<= 3 s simulated)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.comms.v2i_link import V2iStats
from lbdrake.errors import ScenarioError
from lbdrake.estimation.accuracy import errors
from lbdrake.estimation.ekf import EkfInnovation
from lbdrake.estimation.scan_matcher import MatcherDiagnostics
from lbdrake.messages import STEREO_RING_OFFSET
from lbdrake.scenario import load_scenario
from lbdrake.sim.outcome import SILENCE_PERIODS, RunLog, fault_detection
from lbdrake.sim.runner import simulate

FILE = SCENARIOS / "blind_corner.yaml"
START, END = 1.0, 2.0
LOG_DT = 0.02  # the scenarios' log rate, 50 Hz


def _scenario(name, policy, faults, *extra, duration=3.0, perception="oracle", localization="ekf"):
    return load_scenario(
        FILE,
        name,
        [
            f"policy: {policy}",
            f"simulation.duration_s: {duration}",
            f"perception_source: {perception}",
            f"localization: {localization}",
            "faults: [" + ", ".join(faults) + "]",
            *extra,
        ],
    )


def _drive(*faults, extra=()):
    """Condition 2 on the oracle reference with the EKF: the rover drives through at 1.2 m/s."""
    s = _scenario("condition_2", "onboard", faults, *extra)
    return s, simulate(s, name="condition_2")


def _at(series, t):
    tv, data = series
    return data[..., min(int(np.searchsorted(tv, t)), len(tv) - 1)]


def _horizontal_variance(result, t):
    P = _at(result.series["ekf_covariance"], t).reshape(15, 15)
    return P[0, 0] + P[1, 1]


@pytest.fixture(scope="module")
def no_fault():
    return _drive()


def _errors_in(result, a, b):
    """Horizontal position and heading RMSE of the EKF vs truth in [a, b)."""
    t, _, _, e = errors(result.series)
    m = (t >= a) & (t < b)
    return np.sqrt(np.mean(e[m, 0] ** 2 + e[m, 1] ** 2)), np.sqrt(np.mean(e[m, 3] ** 2))


# -- lidar and scan matcher: the EKF gets no scan updates, coasts on the IMU --------------------


@pytest.mark.parametrize("kind", ["blackout", "freeze"])
def test_a_lidar_blackout_or_freeze_stops_the_scan_updates_and_the_ekf_grows_its_covariance(kind):
    s, r = _drive(f"{{target: lidar, kind: {kind}, start_s: {START}, end_s: {END}}}")
    period = 1.0 / r.built.lidars[0].spec.rotation_rate_hz
    accepted = lambda t: EkfInnovation(_at(r.series["ekf_innovation"], t)).scan_accepted
    # Scans came at the lidar rate before; none in the window (the one matched just after START
    # was published before it); they come back after it.
    assert accepted(START) >= 8
    assert accepted(START + period) == accepted(END - LOG_DT)
    assert accepted(END + 0.5) - accepted(END) >= 3
    assert _horizontal_variance(r, END - LOG_DT) > 3 * _horizontal_variance(r, START)
    (f,) = r.outcome.faults
    # The scan stamp the readers see stands still from the last scan before START (published up
    # to a period before it): silent after 1.5 periods, seen at the next log sample.
    assert START + (SILENCE_PERIODS - 1) * period <= f["detected_s"] <= START + SILENCE_PERIODS * period + LOG_DT
    assert f["reacted_s"] is None and "stopped advancing" in f["detection"]


def test_a_degraded_lidar_rate_passes_every_nth_scan():
    s, r = _drive(f"{{target: lidar, kind: degraded_rate, factor: 3, start_s: {START}, end_s: 2.5}}")
    tv, inn = r.series["ekf_innovation"]
    accepted = EkfInnovation(inn).scan_accepted
    n = lambda a, b: accepted[np.searchsorted(tv, b)] - accepted[np.searchsorted(tv, a)]
    # 15 scans published in the 1.5 s window at 10 Hz: 5 pass (give or take the edges).
    assert 4 <= n(START, 2.5) <= 6
    assert n(0.0, START) >= 8 and n(2.5, 3.0 - LOG_DT) >= 3
    assert r.outcome.faults[0]["detected_s"] is not None


def test_a_scan_matcher_blackout_keeps_the_matcher_running_but_the_ekf_gets_nothing(no_fault):
    s, r = _drive(f"{{target: scan_matcher, kind: blackout, start_s: {START}, end_s: {END}}}")
    tv, inn = r.series["ekf_innovation"]
    ekf_accepted = EkfInnovation(inn).scan_accepted
    td, diag = r.series["scan_match_diagnostics"]
    matched = MatcherDiagnostics(diag).accepted_count
    i0, i1 = np.searchsorted(tv, START + 0.1), np.searchsorted(tv, END - LOG_DT)
    assert ekf_accepted[i1] == ekf_accepted[i0]
    assert matched[np.searchsorted(td, END - LOG_DT)] - matched[np.searchsorted(td, START + 0.1)] >= 8
    assert _horizontal_variance(r, END - LOG_DT) > 3 * _horizontal_variance(no_fault[1], END - LOG_DT)
    (f,) = r.outcome.faults
    # The EKF's own flag: its newest scan-pose measurement SILENCE_PERIODS scan periods old (the
    # last one handed on was taken up to two periods before START).
    period = 1.0 / r.built.lidars[0].spec.rotation_rate_hz
    assert START + (SILENCE_PERIODS - 2) * period <= f["detected_s"] <= START + SILENCE_PERIODS * period + LOG_DT
    assert f["detection"].startswith("the EKF: no new scan-pose measurement")
    age = EkfInnovation(inn).scan_age_s
    assert np.all(age[(tv > START + 0.3) & (tv < END)] > SILENCE_PERIODS * period)
    assert np.all(age[(tv > 0.5) & (tv < START)] <= 2 * period + LOG_DT)


# -- GNSS -------------------------------------------------------------------------------------------


def test_a_gnss_blackout_gives_the_ekf_no_fix_in_the_window():
    s, r = _drive(f"{{target: gnss, kind: blackout, start_s: {START}, end_s: {END}}}", extra=["gnss: {enabled: true}"])
    tv, inn = r.series["ekf_innovation"]
    fixes = EkfInnovation(inn).gnss_accepted
    at = lambda t: fixes[min(int(np.searchsorted(tv, t)), len(tv) - 1)]
    assert at(START) >= 4  # 5 Hz before
    assert at(END - LOG_DT) == at(START)  # none in the window
    assert at(2.95) - at(END) >= 3  # and back after it
    (f,) = r.outcome.faults
    # The first fix taken in the window reports no position.
    assert START <= f["detected_s"] <= START + 1 / s.gnss.rate_hz + LOG_DT


# -- IMU ------------------------------------------------------------------------------------------


def test_an_imu_bias_step_makes_the_ekf_drift_and_its_scan_gate_shows_it(no_fault):
    s, r = _drive(f"{{target: imu, kind: bias_step, start_s: {START}, end_s: 2.5, bias: [0.5, 0, 0, 0, 0, 0.05]}}")
    pos0, yaw0 = _errors_in(no_fault[1], START, 2.5)
    pos, yaw = _errors_in(r, START, 2.5)
    # 0.05 rad/s of gyro bias: the heading drifts by degrees (vs hundredths without the fault),
    # faster than the filter's bias states follow, and its gate then rejects the scan matches.
    assert yaw > 20 * yaw0 and pos > 3 * pos0
    assert _errors_in(r, 0.0, START) == _errors_in(no_fault[1], 0.0, START)  # nothing before
    (f,) = r.outcome.faults
    assert f["detected_s"] is not None and START <= f["detected_s"] < 2.5
    assert r.outcome.scan_matches_gated > no_fault[1].outcome.scan_matches_gated


def test_an_imu_noise_burst_makes_the_estimate_noisier(no_fault):
    s, r = _drive(f"{{target: imu, kind: noise_burst, start_s: {START}, end_s: 2.5, factor: 100}}")
    pos0, yaw0 = _errors_in(no_fault[1], START, 2.5)
    pos, yaw = _errors_in(r, START, 2.5)
    # The heading integrates the gyro's noise directly; the position is held by the scan
    # matches, and one run's error there moves with sub-millimetre changes to the scans (the
    # no-fault RMSE was 5.1, 6.4 and 7.4 mm with the moving car placed three ways), so its
    # margin is smaller.
    assert yaw > 3 * yaw0 and pos > 1.3 * pos0
    assert _errors_in(r, 0.0, START) == _errors_in(no_fault[1], 0.0, START)


def test_an_imu_blackout_repeats_the_last_sample_which_the_ekf_flags_and_coasts_on(no_fault):
    from lbdrake.estimation.ekf import IMU_SILENT_PERIODS

    s, r = _drive(f"{{target: imu, kind: blackout, start_s: {START}, end_s: {END}}}")
    tv, sample = r.series["fault_imu"]
    stamp = sample[6]
    inside = (tv >= START + LOG_DT) & (tv < END)
    assert np.all(stamp[inside] == stamp[np.searchsorted(tv, START)]) and stamp[inside][0] < START
    assert np.all(np.diff(stamp[tv < START]) > 0)  # new samples at every log sample before
    (f,) = r.outcome.faults
    # The EKF: its newest sample IMU_SILENT_PERIODS sample periods old, seen at the next log sample.
    assert START <= f["detected_s"] <= START + IMU_SILENT_PERIODS / s.ego.imu.rate_hz + LOG_DT + 1e-9
    assert f["detection"].startswith("the EKF: its newest IMU sample older")
    # It coasts on the held sample with inflated noise: its covariance is larger than without the
    # fault (the scan matches still hold it down: 1.7x measured; without the inflation it is 1x).
    assert _horizontal_variance(r, END - LOG_DT) > 1.3 * _horizontal_variance(no_fault[1], END - LOG_DT)


# -- stereo ------------------------------------------------------------------------------------------


def _stereo_run(kind):
    """Condition 2 on the sensor stack (fast stereo), stepped by hand: the stereo points the
    fusion hands the detector at a few times, and the outcome's reading of the fault."""
    s = _scenario(
        "condition_2",
        "onboard",
        [f"{{target: stereo, kind: {kind}, start_s: 0.5, end_s: 1.0}}"],
        "ego: {stereo: {mode: fast}}",
        duration=1.3,
        perception="sensors",
        localization="ground_truth",
    )
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    sim.Initialize()
    counts = {}
    for t in (0.45, 0.6, 0.8, 0.95, 1.15):
        sim.AdvanceTo(t)
        fused = built.detector.GetInputPort("scan").Eval(built.detector.GetMyContextFromRoot(ctx))
        counts[t] = int(np.sum(fused.ring >= STEREO_RING_OFFSET))
    series = {
        k: (log.FindLog(ctx).sample_times().copy(), log.FindLog(ctx).data().copy()) for k, log in built.loggers.items()
    }
    return s, built, series, counts


@pytest.mark.parametrize("kind", ["blackout", "freeze"])
def test_a_stereo_blackout_empties_and_a_freeze_repeats_the_points_the_fusion_gets(kind):
    s, built, series, counts = _stereo_run(kind)
    assert counts[0.45] > 1000 and counts[1.15] > 1000
    inside = [counts[t] for t in (0.6, 0.8, 0.95)]
    if kind == "blackout":
        assert inside == [0, 0, 0]
    else:
        # The old frame (captured at 0.4 s, the last before 0.5 s) is fused while it is within the
        # fusion's max_age_periods (3 frames, 0.3 s) of the scan (started 0.7 s at the latest by
        # 0.8 s), then no more (the scan of 0.95 s started 0.8 s or later): the scan stands alone.
        assert inside[0] > 1000 and inside[2] == 0
    tv, stamp = series["fault_stereo"]
    window = (tv >= 0.5 + LOG_DT) & (tv < 1.0)
    assert len(set(stamp[0, window])) == 1 and stamp[0, window][0] < 0.5
    detected, how = fault_detection(built, RunLog.of(series), s.faults[0])
    period = 1.0 / s.ego.stereo.rate_hz
    assert 0.5 <= detected <= 0.5 + SILENCE_PERIODS * period + LOG_DT
    assert "fuses none older than" in how


# -- pole camera over the link ----------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["blackout", "freeze"])
def test_a_pole_camera_blackout_ages_the_v2i_data_until_the_connected_rover_counts_the_link_lost(kind):
    s = _scenario(
        "condition_3",
        "connected",
        [f"{{target: pole_camera, kind: {kind}, start_s: 0.5}}"],
        duration=2.5,
        localization="ground_truth",
    )
    r = simulate(s, name="condition_3")
    o = r.outcome
    # Every message is delivered (the link is fine), but what it carries stops at 0.5 s.
    assert o.v2i_lost == 0 and o.v2i_delivered >= 0.9 * o.v2i_sent
    tv, stats = r.series["v2i_stats"]
    age = V2iStats(stats).data_age_s
    assert age[np.searchsorted(tv, 2.4)] > 1.5
    (f,) = o.faults
    limit = s.controller.v2i_lost_s
    assert 0.5 + limit - 0.3 <= f["detected_s"] <= 0.5 + limit + LOG_DT
    assert f["reacted_s"] is not None and f["reacted_s"] >= f["detected_s"]
    assert not o.collision


# -- a fault on something the scenario lacks ---------------------------------------------------------


def test_a_fault_on_a_producer_the_scenario_lacks_is_refused_naming_the_field():
    # Refused when the scenario is loaded (naming the file and scenario), before anything is built.
    with pytest.raises(ScenarioError) as e:
        _scenario(
            "condition_2",
            "onboard",
            ["{target: imu, kind: bias_step, bias: [0, 0, 0, 0, 0, 0.1]}", "{target: gnss, kind: blackout}"],
            duration=0.1,
        )
    assert "field 'faults[1].target'" in str(e.value) and "gnss.enabled" in str(e.value)
    assert "blind_corner.yaml: scenario 'condition_2'" in str(e.value)
    assert "\n" not in str(e.value)


def test_after_a_gyro_bias_step_the_ekf_resets_from_the_scan_matches_and_recovers():
    # 0.05 rad/s of gyro bias for 1 s: the heading drifts faster than the bias states follow and
    # the gate rejects every scan match. Without the consecutive-rejection reset the filter never
    # takes one again (still 0.8 m and ~3 deg off a second after the fault); with it, it
    # re-initialises from the match and is back to centimetres once the fault is over.
    fault = "{target: imu, kind: bias_step, start_s: 1.0, end_s: 2.0, bias: [0.5, 0, 0, 0, 0, 0.05]}"
    _, r = _drive(fault, extra=("simulation.duration_s: 3.5",))
    _, never = _drive(fault, extra=("simulation.duration_s: 3.5", "ekf.reset_after_rejections: 0"))
    pos, yaw = _errors_in(r, 2.8, 3.5)
    pos_never, yaw_never = _errors_in(never, 2.8, 3.5)
    assert r.outcome.ekf_pose_resets >= 1 and never.outcome.ekf_pose_resets == 0
    assert pos < 0.05 and yaw < 0.2  # m, deg: the no-fault run's order
    assert pos_never > 5 * pos and yaw_never > 5 * yaw


# -- a silent lidar under caution ----------------------------------------------------------------


def test_a_lidar_blackout_takes_the_lidar_out_of_what_caution_trusts_while_it_lasts():
    # onboard_cautious on the sensor stack (fast stereo): the occlusion monitor counts the lidar
    # silent once its newest scan is SILENT_AFTER_PERIODS periods old, its coverage then drops out
    # (the stereo camera's remains), and it counts again with the first scan after the window.
    from lbdrake.perception.occlusion_monitor import SILENT_AFTER_PERIODS

    a, b = 0.3, 0.8
    s = _scenario(
        "condition_3",
        "onboard_cautious",
        [f"{{target: lidar, kind: blackout, start_s: {a}, end_s: {b}}}"],
        "ego: {stereo: {mode: fast}}",
        duration=1.2,
        perception="sensors",
        localization="ground_truth",
    )
    r = simulate(s, name="condition_3")
    tv, silent = r.series["occlusion_silent"]
    period = 1.0 / r.built.lidars[0].spec.rotation_rate_hz
    limit = SILENT_AFTER_PERIODS * period
    # The last scan handed on completed before a (one completing at a is in the window): it
    # started at a - 2 periods or later; the monitor looks every 0.1 s, the log every LOG_DT.
    onset = tv[np.flatnonzero(silent[0] > 0.5)[0]]
    assert a - 2 * period + limit - 1e-9 <= onset <= a - period + limit + 0.1 + LOG_DT + 1e-9
    back = tv[(tv > onset) & (silent[0] < 0.5)][0]
    assert b - 1e-9 <= back <= b + period + 0.1 + LOG_DT + 1e-9  # the first scan completing at or after b
    assert np.all(silent[1] < 0.5)  # the stereo kept speaking
    (f,) = r.outcome.faults
    assert f["detected_s"] == pytest.approx(onset) and "occlusion monitor" in f["detection"]


def test_an_imu_silent_from_the_start_leaves_the_ekf_coasting_not_standing_still():
    # No sample at all for the first second: the EKF coasts at its initial velocity with a
    # vehicle's process noise, so the scan matches are taken (none gated, no pose reset) and it
    # stays within centimetres; standing still at the start pose it was 1.2 m off after a second.
    s, r = _drive("{target: imu, kind: blackout, start_s: 0.0, end_s: 1.0}")
    o = r.outcome
    assert o.scan_matches_gated == 0 and o.ekf_pose_resets == 0
    t, _, _, e = errors(r.series)
    assert np.max(np.hypot(e[:, 0], e[:, 1])[t > 0.2]) < 0.1
    (f,) = o.faults
    assert f["detected_s"] == 0.0 and f["detection"].startswith("the EKF")
