"""The camera tracker: constant-velocity Kalman tracks with gated association."""

import math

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
    for k in range(90):  # 3 s at 30 Hz, 3 m/s down the lane
        t = k / 30
        gap = 1.0 <= t < 1.5
        dets = [] if gap else [_Det((1.75 + rng.normal(0, 0.03), 6.0 - 3.0 * t + rng.normal(0, 0.03)))]
        state = tracking.step(state, dets, t, cfg)
        ids.update(tr.id for tr in state.tracks)
    assert ids == {0}
    (tr,) = state.tracks
    assert tr.x[3] == pytest.approx(-3.0, abs=0.2)


class _OnSurface(_Det):
    def __init__(self, p, surface_dir):
        super().__init__(p)
        self.surface_dir = surface_dir


def _track(detections, config, dt=0.1):
    """Steps a tracker through one detection per period; returns the single track after each."""
    state, tracks = tracking.TrackerState(), []
    for k, d in enumerate(detections):
        state = tracking.step(state, [d], k * dt, config)
        (tr,) = state.tracks
        tracks.append(tr)
    return tracks


@pytest.mark.parametrize("checks", [0, 1, 3])
def test_a_velocity_is_trusted_once_it_has_predicted_velocity_checks_detections(checks):
    # A steady 1 m/s mover: the first two detections give its velocity, each later one that falls
    # where it predicted counts, so it is trusted from detection max(confirm_hits, 2 + checks) on.
    cfg = tracking.TrackerConfig(confirm_hits=2, velocity_checks=checks)
    tracks = _track([_Det((0.1 * k, 0.0)) for k in range(8)], cfg)
    first = max(cfg.confirm_hits, 2 + checks)
    assert [tracking.velocity_trusted(tr, cfg) for tr in tracks] == [k + 1 >= first for k in range(8)]
    assert tracks[-1].x[2] == pytest.approx(1.0, abs=0.05)


def test_a_detection_off_the_predicted_path_withdraws_the_trust_in_the_velocity():
    # A steady 1 m/s mover along x, then one detection off its path across it, inside the
    # association gate (so it is associated) but beyond the consistency gate: the velocity that
    # failed to predict it is no longer trusted; with no checks required it would stay trusted.
    # Its normalised innovation is set between the two gates from the constant-velocity model:
    # S = (F P F^T + q^2 G G^T)_yy + sigma^2.
    dt = 0.1
    for checks, trusted_after in ((1, False), (0, True)):
        cfg = tracking.TrackerConfig(measurement_sigma_m=0.05, velocity_checks=checks)
        tracks = _track([_Det((0.1 * k, 0.0)) for k in range(10)], cfg, dt)
        tr = tracks[-1]
        assert tracking.velocity_trusted(tr, cfg)
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
        S_yy = (F @ tr.P @ F.T + cfg.accel_noise**2 * G @ G.T)[1, 1] + cfg.measurement_sigma_m**2
        nis = 0.5 * (cfg.consistency_chi2 + cfg.gate_chi2)
        offset = math.sqrt(nis * S_yy)
        assert offset <= cfg.gate_m
        state = tracking.TrackerState(tuple(tracks[-1:]), 1)
        (after,) = tracking.step(state, [_Det((1.0, offset))], 10 * dt, cfg).tracks
        assert after.hits == tr.hits + 1  # associated
        assert tracking.velocity_trusted(after, cfg) is trusted_after


def test_a_detection_sliding_along_its_static_surface_gives_no_velocity_along_it():
    # The visible part of a wall along x slides at 1.2 m/s (the viewpoint moves): on its surface,
    # the position along it is not measured and the velocity along it forgotten, so the track
    # stays where it began along the wall (while the part is within its gate), with no speed and
    # no trusted velocity.
    cfg = tracking.TrackerConfig(measurement_sigma_m=0.15, velocity_checks=1)
    step = 0.12
    n = math.ceil(cfg.gate_m / step)
    tracks = _track([_OnSurface((step * k, 0.75), (1.0, 0.0)) for k in range(n)], cfg)
    for tr in tracks:
        assert tr.x[0] == pytest.approx(0.0) and tr.x[2] == pytest.approx(0.0)
        assert not tracking.velocity_trusted(tr, cfg)
    assert tracks[-1].x[1] == pytest.approx(0.75)


def test_an_object_crossing_a_wall_line_keeps_its_velocity_across_it():
    # An RC car driving at 3 m/s across the line of a wall (along -y, the wall along x), each
    # detection flagged as on that line: the velocity across the surface is kept and trusted.
    cfg = tracking.TrackerConfig(measurement_sigma_m=0.15, velocity_checks=1)
    tracks = _track(
        [_Det((1.75, 3.0 - 0.3 * k)) for k in range(6)]
        + [_OnSurface((1.75, 3.0 - 0.3 * k), (1.0, 0.0)) for k in range(6, 9)],
        cfg,
    )
    assert all(tracking.velocity_trusted(tr, cfg) for tr in tracks[6:])
    assert tracks[-1].x[3] == pytest.approx(-3.0, abs=0.3)


def test_a_tentative_track_is_dropped_soon_and_cannot_be_confirmed_by_a_stranger_a_second_later():
    # The family's setback_2p0_connected ghost, by hand at the camera's 30 Hz: one detection of
    # two merged blobs at (1.48, -0.73) starts a track; the rover's own track goes on at
    # (0.6, 0.0). A second later a second detection of the rover (its blob split) falls inside
    # the one-detection track's widened gate. Kept for max_coast_s, that track would be confirmed
    # with the velocity of two unrelated detections a second apart: (-0.88, 0.73) m/s.
    cfg = tracking.TrackerConfig(measurement_sigma_m=0.05, gate_m=1.5, max_coast_s=1.0)
    assert cfg.tentative_coast_s < 1.0 / 30 * 6  # a few frames
    for keep_tentative, expected in [(True, {0, 1}), (False, {0})]:
        c = tracking.TrackerConfig(**{**cfg.__dict__, "tentative_coast_s": 1.0 if keep_tentative else 0.15})
        state = tracking.step(tracking.TrackerState(), [_Det((0.6, 0.0))], 0.0, c)
        state = tracking.step(state, [_Det((0.6, 0.0)), _Det((1.48, -0.73))], 1 / 30, c)
        for k in range(2, 31):  # the rover alone for a second
            state = tracking.step(state, [_Det((0.6, 0.0))], k / 30, c)
        state = tracking.step(state, [_Det((0.6, 0.0)), _Det((0.6, 0.0))], 31 / 30, c)
        confirmed = {tr.id for tr in state.tracks if tr.hits >= c.confirm_hits}
        assert confirmed == expected
        if keep_tentative:
            (ghost,) = [tr for tr in state.tracks if tr.id == 1]
            assert ghost.x[2:] == pytest.approx(((0.6 - 1.48) / 1.0, 0.73 / 1.0), abs=0.05)
    # A confirmed track still coasts through a half-second gap (the test above), a tentative one
    # through a missed frame or four at 30 Hz.
    state = tracking.step(tracking.TrackerState(), [_Det((0.0, 0.0))], 0.0, cfg)
    assert tracking.step(state, [], 0.1, cfg).tracks and not tracking.step(state, [], 0.2, cfg).tracks
