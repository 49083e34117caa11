"""Localization statistics and TUM trajectories (lbdrake/evaluation/localization.py) on
synthetic errors whose values are worked out by hand."""

import math

import numpy as np
import pytest

from lbdrake.evaluation.localization import AxisStats, errors, outage_mask, stats, write_tum
from lbdrake.sensors.gnss import GnssZone


def test_axis_stats_of_a_hand_worked_error_sequence():
    # e = [1, -1, 2, 0]: mean 0.5, mean |e| 1, mean e^2 = 6/4 = 1.5, population variance
    # 1.5 - 0.25 = 1.25, RMSE sqrt(1.5), largest |e| 2.
    s = AxisStats.of(np.array([1.0, -1.0, 2.0, 0.0]))
    assert s.ME == pytest.approx(0.5)
    assert s.MAE == pytest.approx(1.0)
    assert s.MSE == pytest.approx(1.5)
    assert s.SD == pytest.approx(math.sqrt(1.25))
    assert s.RMSE == pytest.approx(math.sqrt(1.5))
    assert s.max_abs == pytest.approx(2.0)
    assert s.RMSE**2 == pytest.approx(s.ME**2 + s.SD**2)  # MSE = bias^2 + variance


def test_axis_stats_of_nothing_are_nan():
    s = AxisStats.of(np.zeros(0))
    assert all(math.isnan(v) for v in (s.ME, s.MAE, s.MSE, s.SD, s.RMSE, s.max_abs))


def test_stats_per_axis_horizontal_rmse_heading_and_mask():
    # Columns east, north, up (m), heading (deg).
    e = np.array([[3.0, 4.0, 1.0, 2.0], [0.0, 0.0, -1.0, -2.0], [-3.0, 0.0, 0.0, 1.0], [1.0, 1.0, 2.0, 0.0]])
    st = stats("run", e)
    assert st.label == "run" and st.samples == 4
    assert st.axes["east"].ME == pytest.approx((3 + 0 - 3 + 1) / 4)
    assert st.axes["north"].MAE == pytest.approx((4 + 0 + 0 + 1) / 4)
    assert st.axes["up"].MSE == pytest.approx((1 + 1 + 0 + 4) / 4)
    # Horizontal: sqrt(mean(east^2 + north^2)) = sqrt((25 + 0 + 9 + 2) / 4) = 3.
    assert st.horizontal_rmse_m == pytest.approx(3.0)
    assert st.heading.RMSE == pytest.approx(math.sqrt((4 + 4 + 1 + 0) / 4))
    assert st.heading.ME == pytest.approx(0.25)
    masked = stats("outage", e, np.array([True, False, True, False]))
    assert masked.samples == 2
    assert masked.horizontal_rmse_m == pytest.approx(math.sqrt((25 + 9) / 2))
    assert masked.axes["east"].ME == pytest.approx(0.0) and masked.axes["east"].SD == pytest.approx(3.0)
    js = st.to_json()
    assert js["horizontal_rmse_m"] == pytest.approx(3.0) and js["axes"]["up"]["MSE"] == pytest.approx(1.5)
    assert js["heading_deg"]["ME"] == pytest.approx(0.25)


def test_errors_align_the_series_and_wrap_the_heading():
    t = np.array([0.0, 0.1, 0.2])
    truth = np.zeros((6, 3))
    truth[5] = [math.radians(-179.0), 0.0, math.radians(90.0)]
    est = truth.copy()
    est[0] += [0.1, -0.2, 0.3]
    est[5] = [math.radians(179.0), math.radians(1.0), math.radians(90.0)]
    # The truth series is one sample longer: errors keep the common length.
    series = {
        "ekf_pose": (t, est),
        "truth_pose": (np.append(t, 0.3), np.concatenate([truth, np.zeros((6, 1))], axis=1)),
    }
    tt, e_est, e_truth, e = errors(series)
    assert len(tt) == 3 and e_est.shape == e_truth.shape == (6, 3)
    np.testing.assert_allclose(e[:, 0], [0.1, -0.2, 0.3])
    np.testing.assert_allclose(e[:, 1:3], 0.0)
    # 179 deg vs -179 deg is 2 deg short of the truth, across the +-180 seam, not 358.
    np.testing.assert_allclose(e[:, 3], [-2.0, 1.0, 0.0], atol=1e-9)


def test_tum_rows_are_time_position_and_the_quaternion_of_the_yaw(tmp_path):
    yaw = math.radians(60.0)
    t = np.array([0.5, 1.25])
    pose = np.array([[1.0, -2.0], [2.0, 3.5], [0.25, 0.0], [0.0, 0.0], [0.0, 0.0], [yaw, -math.pi / 2]])
    path = tmp_path / "estimate.tum"
    write_tum(path, t, pose)
    rows = [list(map(float, line.split())) for line in path.read_text().splitlines()]
    assert len(rows) == 2 and all(len(r) == 8 for r in rows)  # t x y z qx qy qz qw
    # A rotation by yaw about z: q = (0, 0, sin(yaw / 2), cos(yaw / 2)).
    np.testing.assert_allclose(
        rows[0], [0.5, 1.0, 2.0, 0.25, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], atol=1e-6
    )
    np.testing.assert_allclose(rows[1], [1.25, -2.0, 3.5, 0.0, 0.0, 0.0, -math.sqrt(0.5), math.sqrt(0.5)], atol=1e-6)


def test_outage_mask_marks_the_samples_inside_outage_zones_only():
    zones = [
        GnssZone(name="car_park", box=[0.0, -1.0, 10.0, 1.0], mode="outage"),
        GnssZone(name="street", box=[-10.0, -1.0, -1.0, 1.0], mode="multipath"),
    ]
    truth = np.zeros((6, 4))
    truth[0] = [5.0, -5.0, 10.0, 11.0]  # inside, multipath, on the edge, outside
    np.testing.assert_array_equal(outage_mask(truth, zones), [True, False, True, False])


def test_tum_stamps_that_do_not_increase_at_one_microsecond_are_refused(tmp_path):
    # evo pairs truth and estimate rows by nearest stamp: two rows on one stamp would pair wrongly.
    pose = np.zeros((6, 3))
    with pytest.raises(ValueError, match="increase strictly"):
        write_tum(tmp_path / "estimate.tum", np.array([0.0, 0.02, 0.0200001]), pose)
    write_tum(tmp_path / "estimate.tum", np.array([0.0, 0.02, 0.020001]), pose)
