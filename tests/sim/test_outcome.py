"""The outcome metrics on synthetic series: each branch of compute_outcome with expectations
computed by hand from the series (a rover braking at a known deceleration, a contact, a junction
crossing, V2I counts)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from lbdrake.comms.v2i_link import V2iStats
from lbdrake.control.collision_aware_controller import ControllerConfig, ControllerStatus, Mode, ThreatMarker
from lbdrake.control.path import Path
from lbdrake.perception.occlusion_monitor import ApproachConfig
from lbdrake.sim.outcome import JUNCTION_CLEAR_M, compute_outcome

DT = 0.02  # log period (s)
V0, A = 2.0, 2.0  # cruise speed (m/s), braking deceleration (m/s^2)
T_BRAKE = 1.0  # brake command at 1 s
WALL_X = 3.8  # a static wall across the path, close enough to need the brakes at 0.95 s


def _series(n=200, brake=True, threat_id=0, at_rest=1.0, with_agent=False):
    t = np.arange(n) * DT
    v = np.where(t < T_BRAKE, V0, np.maximum(V0 - A * (t - T_BRAKE), 0.0)) if brake else np.full(n, V0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    ego = np.zeros((6, n))
    ego[0], ego[3] = x, v
    status = ControllerStatus(np.zeros((len(ControllerStatus.get_fields()), n)))
    status.threat_id[:] = ThreatMarker.NONE
    status.threat_x[:] = np.nan
    status.threat_y[:] = np.nan
    cmd = np.zeros((2, n))
    if brake:
        on = t >= T_BRAKE
        status.mode[on], status.threat_id[on], status.threat_at_rest[on] = Mode.STOP, threat_id, at_rest
        cmd[0, on] = -A
    gaps = np.vstack([WALL_X - (x + 0.3)])  # rover front 0.3 m ahead of its origin
    series = {
        "ego_state": (t, ego),
        "controller_status": (t, status[:]),
        "controller_command": (t, cmd),
        "gaps": (t, gaps),
    }
    if with_agent:
        agent = np.zeros((6, n))
        agent[0], agent[1] = 3.0, 5.0 - 2.0 * t  # crossing the path at x = 3 from y = 5
        series["rc_car_state"] = (t, agent)
    return series


def _built(policy="onboard", source="oracle", approaches=(), agents=()):
    cfg = ControllerConfig()
    scenario = SimpleNamespace(
        policy=policy,
        perception_source=source,
        seed=7,
        localization="ground_truth",
        faults=[],
        controller=cfg,
        occlusion_approaches=list(approaches),
    )
    ego = SimpleNamespace(path=Path([[0.0, 0.0], [20.0, 0.0]]), rear_length=0.3, half_length=0.3, half_width=0.25)
    controller = SimpleNamespace(stopping_need=lambda v: v**2 / (2 * A) + cfg.stop_margin_m)
    return SimpleNamespace(
        scenario=scenario,
        ego=ego,
        agents=list(agents),
        controller=controller,
        perception=SimpleNamespace(target_names=["far_wall"], dynamic_target_names=[]),
        monitor=SimpleNamespace(other_names=["far_wall"], agent_slots=[]),
        static_footprints=[("far_wall", (WALL_X + 0.1, 0.0), 0.0, (0.1, 2.0))],
    )


def _outcome(built, series, end=None, t_end=4.0):
    return compute_outcome(
        built, series, end or {"reason": "stopped", "contact": None}, t_end, 1.0, "synthetic", np.zeros(0)
    )


def test_braking_distance_is_the_travel_from_brake_onset_to_standstill():
    o = _outcome(_built(), _series())
    assert o.brake_onset_s == pytest.approx(T_BRAKE) and o.brake_cause == "far_wall"
    assert o.ego_speed_at_brake_mps == pytest.approx(V0)
    assert o.stopped
    # v^2 / 2a for a constant deceleration, up to one log step of the discretised travel.
    assert o.braking_distance_m == pytest.approx(V0**2 / (2 * A), abs=V0 * DT)
    # Stop gap: the wall minus the front at rest.
    x_rest = V0 * T_BRAKE + V0**2 / (2 * A)
    assert o.stop_gap_m == pytest.approx(WALL_X - (x_rest + 0.3), abs=V0 * DT)
    assert o.gap_at_brake_m == pytest.approx(WALL_X - (V0 * T_BRAKE + 0.3), abs=V0 * DT)
    assert not o.collision and o.min_gap_m is None  # no agent in this scene


def test_response_from_the_stopping_envelope_for_an_obstacle_at_rest():
    # The wall is the threat and at rest: braking became necessary when the gap fell to the
    # stopping need v^2/2a + margin (at constant speed V0: gap = need at x = WALL_X - 0.3 - need).
    built = _built()
    built.perception.dynamic_target_names = ["far_wall"]
    o = compute_outcome(built, _series(), {"reason": "stopped", "contact": None}, 4.0, 1.0, "s", np.array([0.0]))
    need = V0**2 / (2 * A) + ControllerConfig().stop_margin_m
    t_necessary = (WALL_X - 0.3 - need) / V0
    assert o.response_basis == "stopping envelope"
    assert o.response_time_s == pytest.approx(T_BRAKE - t_necessary, abs=DT)


def test_a_collision_ends_with_zero_gap_and_names_the_other_body():
    built = _built(agents=[SimpleNamespace(name="rc_car", half_length=0.2, half_width=0.1)])
    built.monitor = SimpleNamespace(other_names=["rc_car", "far_wall"], agent_slots=[0])
    series = _series(brake=False, with_agent=True)
    series["gaps"] = (series["gaps"][0], np.vstack([np.full(200, 0.4), series["gaps"][1]]))
    o = _outcome(built, series, {"reason": "collision", "contact": (1.5, 0, 2.8)}, t_end=1.5)
    assert o.collision and o.collision_with == "rc_car" and o.collision_speed_mps == 2.8
    assert o.min_gap_m == 0.0 and not o.stopped and o.brake_onset_s is None


def test_junction_cleared_when_the_rear_is_past_the_lane():
    lane_x = 3.0
    built = _built(approaches=[ApproachConfig(name="left", lane=[[lane_x, 0.5], [lane_x, 12.0]])])
    o = _outcome(built, _series(brake=False), {"reason": "duration", "contact": None})
    # Rear = origin - rear_length; cleared at the first sample with x - 0.3 >= lane_x + 0.5.
    t_clear = (lane_x + JUNCTION_CLEAR_M + 0.3) / V0
    assert o.junction_clear_s == pytest.approx(t_clear, abs=DT)


def test_v2i_fields_are_the_last_stats_sample():
    series = _series()
    stats = V2iStats(np.zeros((len(V2iStats.get_fields()), 200)))
    stats.sent[:] = np.arange(200)
    stats.delivered[:], stats.lost[:], stats.stale_arrivals[:] = 150, 40, 3
    series["v2i_stats"] = (series["gaps"][0], stats[:])
    o = _outcome(_built(), series)
    assert (o.v2i_sent, o.v2i_delivered, o.v2i_lost, o.v2i_stale) == (199, 150, 40, 3)


def test_a_sensor_obstacle_is_named_after_the_nearest_true_body_within_a_metre():
    series = _series(threat_id=123456)  # a detector's obstacle id, not the oracle's
    status = ControllerStatus(series["controller_status"][1])
    status.threat_x[:], status.threat_y[:] = WALL_X - 0.5, 0.0  # 0.4 m in front of the wall's face
    assert _outcome(_built(), series).brake_cause == "far_wall"
    status.threat_x[:] = WALL_X - 1.5  # 1.4 m away: nothing it could be
    assert _outcome(_built(), series).brake_cause is None


def test_slow_onset_is_reported_apart_from_brake_onset():
    series = _series(brake=False)
    status = ControllerStatus(series["controller_status"][1])
    status.mode[50:] = Mode.SLOW
    o = _outcome(_built(), series, {"reason": "duration", "contact": None})
    assert o.slow_onset_s == pytest.approx(50 * DT) and o.brake_onset_s is None and o.stop_gap_m is None
    assert math.isclose(o.real_time_factor, 4.0)


def test_the_junction_is_cleared_when_the_rear_is_past_every_approach():
    near, far = 2.0, 4.5
    built = _built(
        approaches=[
            ApproachConfig(name="far", lane=[[far, 0.5], [far, 12.0]]),
            ApproachConfig(name="near", lane=[[near, 0.5], [near, -12.0]]),
        ]
    )
    o = _outcome(built, _series(brake=False), {"reason": "duration", "contact": None})
    t_of = {a["name"]: a["clear_s"] for a in o.approaches}
    assert t_of["near"] == pytest.approx((near + JUNCTION_CLEAR_M + 0.3) / V0, abs=DT)
    assert t_of["far"] == pytest.approx((far + JUNCTION_CLEAR_M + 0.3) / V0, abs=DT)
    assert o.junction_clear_s == t_of["far"]  # the last approach decides, whatever the order


def test_a_threat_is_named_by_the_body_there_now_or_where_it_was_when_captured():
    # The RC car crosses x = 3 from y = 5 at 2 m/s: at y = 0 at 2.5 s. A sensor track at (3, 0)
    # captured at 2.5 s still held at 3.5 s (the car is 2 m on by then): the car was behind it;
    # the same position with no capture time, or captured when the car was 4 m away, is a ghost.
    from lbdrake.sim.outcome import RunLog, name_threat

    built = _built(agents=[SimpleNamespace(name="rc_car", half_length=0.2, half_width=0.1)])
    built.static_footprints = []  # no wall near the track
    series = _series(with_agent=True)
    status = ControllerStatus(series["controller_status"][1])
    i = int(round(3.5 / DT))
    status.threat_id[i], status.threat_x[i], status.threat_y[i] = 100_014, 3.0, 0.0
    log = RunLog.of(series)
    for stamp, name in ((2.5, "rc_car"), (np.nan, None), (0.5, None)):
        status.threat_stamp_s[i] = stamp
        assert name_threat(built, RunLog.of(series), i) == name, stamp
    assert log.ts[i] == pytest.approx(3.5)
