"""DetectionRecorder through its ports: the first time each channel reported each agent, credited
only for a report that lay on the agent where the agent truly was at the report's capture time."""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform

from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.sim.detection_recorder import POSITION_SIGMAS, DetectionRecorder

EGO, CAR_A, CAR_B = 0, 1, 2  # body indices into body_poses
RADIUS = math.hypot(0.25, 0.12)  # the agents' footprint radius
MATCH = 0.5
POSES = [RigidTransform([0.0, 0.0, 0.0]), RigidTransform([2.0, 3.0, 0.0]), RigidTransform([-4.0, 1.0, 0.0])]


def _recorder(**kw):
    rec = DetectionRecorder(
        ["lidar", "v2i"], [(CAR_A, RADIUS), (CAR_B, RADIUS)], EGO, rate_hz=50.0, match_radius_m=MATCH, **kw
    )
    ctx = rec.CreateDefaultContext()
    rec.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make(POSES))
    return rec, ctx


def _report(rec, ctx, t, lidar=(), v2i=(), poses=None):
    ctx.SetTime(t)
    if poses is not None:
        rec.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make(poses))
    for channel, obstacles in (("lidar", lidar), ("v2i", v2i)):
        rec.GetInputPort(f"obstacles_{channel}").FixValue(ctx, AbstractValue.Make(ObstacleList(tuple(obstacles))))
    rec.ExecuteForcedEvents(ctx)
    return rec.first_found(ctx)


def _at(xy, stamp=0.0, v=(0.0, 0.0), **kw):
    return Obstacle(
        id=1, name="", source="lidar", stamp=stamp, p_W=tuple(xy), yaw=0.0, half_extents=(0.25, 0.12), v_W=v, **kw
    )


def test_first_report_per_channel_and_agent_is_kept():
    rec, ctx = _recorder()
    found = _report(rec, ctx, 0.0)
    assert found == {"lidar": [math.inf, math.inf], "v2i": [math.inf, math.inf]}
    # Within footprint radius + match radius of car A (0.7 m off, radius + match = 0.777 m).
    found = _report(rec, ctx, 0.2, lidar=[_at((2.7, 3.0), stamp=0.2)])
    assert found == {"lidar": [0.2, math.inf], "v2i": [math.inf, math.inf]}
    found = _report(rec, ctx, 0.5, lidar=[_at((2.0, 3.0), stamp=0.5)], v2i=[_at((-4.0, 1.2), stamp=0.5)])
    assert found == {"lidar": [0.2, math.inf], "v2i": [math.inf, 0.5]}  # the first time stays
    found = _report(rec, ctx, 0.7, v2i=[_at((2.0, 3.1), stamp=0.7)])
    assert found == {"lidar": [0.2, math.inf], "v2i": [0.7, 0.5]}
    # The output port: channel-major [channel][agent].
    np.testing.assert_array_equal(rec.GetOutputPort("first_found_s").Eval(ctx), [0.2, np.inf, 0.7, 0.5])


def test_reports_that_do_not_lie_on_the_agent_are_not_credited():
    rec, ctx = _recorder()
    far = _at((2.0 + RADIUS + MATCH + 0.02, 3.0), stamp=0.1)  # just beyond the match
    wall = _at((2.0, 3.0), stamp=0.1, static=True)  # static structure
    found = _report(rec, ctx, 0.1, lidar=[far, wall])
    assert found["lidar"] == [math.inf, math.inf]
    # Within the match radius of an agent but nearer the rover: the rover seeing itself.
    rec = DetectionRecorder(["lidar"], [(CAR_A, 1.0)], EGO, rate_hz=50.0, match_radius_m=MATCH)
    ctx = rec.CreateDefaultContext()
    rec.GetInputPort("body_poses").FixValue(
        ctx, AbstractValue.Make([RigidTransform([0.0, 0.0, 0.0]), RigidTransform([1.2, 0.0, 0.0])])
    )
    ctx.SetTime(0.1)
    rec.GetInputPort("obstacles_lidar").FixValue(ctx, AbstractValue.Make(ObstacleList((_at((0.5, 0.0), stamp=0.1),))))
    rec.ExecuteForcedEvents(ctx)
    assert rec.first_found(ctx)["lidar"] == [math.inf]  # 0.7 m from the car, 0.5 m from the rover


def test_a_wall_fragment_beside_the_agent_is_not_credited():
    # Issue 13 defect 7: an unconfirmed track on a wall 1.64 m from the car, 0.3 s old (its
    # velocity not estimated yet). The car stood still: it never was where the fragment is, and
    # its age is no reason to look further (the old rule added 4.5 m/s x age = 1.35 m of slack).
    rec, ctx = _recorder()
    _report(rec, ctx, 0.0)
    fragment = _at((2.0 + 1.64, 3.0), stamp=0.0, velocity_known=False)  # further still from the rover
    assert np.linalg.norm(np.subtract(fragment.p_W, (2.0, 3.0))) > RADIUS + MATCH
    assert _report(rec, ctx, 0.3, lidar=[fragment])["lidar"][0] == math.inf
    # Its own uncertainty widens the match by POSITION_SIGMAS sigma, no more: a report whose
    # POSITION_SIGMAS sigma reach 1 cm past the agent's footprint + margin is credited, one
    # whose reach ends 1 cm short of it is not.
    reach = RADIUS + MATCH
    sigma = (1.64 - reach) / POSITION_SIGMAS
    short = dc.replace(fragment, position_sigma=sigma - 0.01 / POSITION_SIGMAS)
    assert _report(rec, ctx, 0.32, lidar=[short])["lidar"][0] == math.inf
    enough = dc.replace(fragment, position_sigma=sigma + 0.01 / POSITION_SIGMAS)
    assert _report(rec, ctx, 0.34, lidar=[enough])["lidar"][0] == 0.34


def _car_a_driving(t):
    """Car A drives -y at 3 m/s through (2, 3) at t = 0.6; the rover and car B stand."""
    return [POSES[EGO], RigidTransform([2.0, 3.0 - 3.0 * (t - 0.6), 0.0]), POSES[CAR_B]]


def _drive(rec, ctx, until, **reports):
    """Updates at 50 Hz (the recorder's rate) from t = 0.5 with car A driving; ``reports`` are
    delivered at ``until``. Returns the first-found times after the last update."""
    for t in np.arange(0.5, until - 1e-9, 0.02):
        _report(rec, ctx, float(t), poses=_car_a_driving(t))
    return _report(rec, ctx, until, poses=_car_a_driving(until), **reports)


def test_old_reports_count_where_the_agent_was_at_their_capture_time():
    # Captured at 0.61 s (between two updates, on car A's centre then: (2, 2.97)) and delivered
    # 0.39 s later, when car A is 1.17 m further on: credited, with or without a velocity.
    for known in (True, False):
        rec, ctx = _recorder()
        old = _at((2.0, 3.0 - 3.0 * 0.01), stamp=0.61, v=(0.0, -3.0) if known else (0.0, 0.0), velocity_known=known)
        assert _drive(rec, ctx, 1.0, lidar=[old])["lidar"][0] == 1.0
    # A report where car A is *now* but that was captured 0.4 s ago, when the car was 1.2 m
    # back: nothing was there at its capture time, so it is not car A.
    rec, ctx = _recorder()
    where_now = _at((2.0, 3.0 - 1.2), stamp=0.6, velocity_known=False)
    assert _drive(rec, ctx, 1.0, lidar=[where_now])["lidar"][0] == math.inf
    # Its capture-time position must lie within radius + match of the car then: 0.02 m beyond it
    # (behind the car, further from the rover) is not credited.
    rec, ctx = _recorder()
    behind = _at((2.0, 3.0 + RADIUS + MATCH + 0.02), stamp=0.6, velocity_known=False)
    assert _drive(rec, ctx, 1.0, lidar=[behind])["lidar"][0] == math.inf


def test_a_report_older_than_the_pose_history_is_not_credited():
    # With 0.2 s of history the recorder no longer knows where car A was 0.4 s ago.
    rec, ctx = _recorder(history_s=0.2)
    old = _at((2.0, 3.0), stamp=0.6)
    assert _drive(rec, ctx, 1.0, lidar=[old])["lidar"][0] == math.inf
    rec, ctx = _recorder(history_s=0.5)
    assert _drive(rec, ctx, 1.0, lidar=[old])["lidar"][0] == 1.0
