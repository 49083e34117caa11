"""The camera tracker: constant-velocity Kalman tracks with gated association."""

import numpy as np
import pytest

from lbdrake.perception import tracking


class _Det:
    def __init__(self, p):
        self.p_W, self.half_extents, self.yaw = p, (0.25, 0.12), 0.0


def test_tracker_keeps_one_identity_through_a_half_second_gap():
    cfg = tracking.TrackerConfig(measurement_sigma_m=0.05, gate_m=1.5, max_coast_s=1.0)
    state = tracking.TrackerState()
    rng = np.random.default_rng(1)
    ids = set()
    for k in range(90):                          # 3 s at 30 Hz, 3 m/s down the lane
        t = k / 30
        gap = 1.0 <= t < 1.5
        dets = [] if gap else [_Det((1.75 + rng.normal(0, 0.03), 6.0 - 3.0 * t + rng.normal(0, 0.03)))]
        state = tracking.step(state, dets, t, cfg)
        ids.update(tr.id for tr in state.tracks)
    assert ids == {0}
    (tr,) = state.tracks
    assert tr.x[3] == pytest.approx(-3.0, abs=0.2)
