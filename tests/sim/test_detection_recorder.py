"""DetectionRecorder through its ports: the first time each channel reported each agent."""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform

from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.sim.detection_recorder import DetectionRecorder

EGO, CAR_A, CAR_B = 0, 1, 2          # body indices into body_poses
RADIUS = math.hypot(0.25, 0.12)      # the agents' footprint radius
MATCH = 0.5
POSES = [RigidTransform([0.0, 0.0, 0.0]), RigidTransform([2.0, 3.0, 0.0]), RigidTransform([-4.0, 1.0, 0.0])]


def _recorder():
    rec = DetectionRecorder(["lidar", "v2i"], [(CAR_A, RADIUS), (CAR_B, RADIUS)], EGO, rate_hz=50.0,
                            match_radius_m=MATCH, max_agent_speed_mps=4.5)
    ctx = rec.CreateDefaultContext()
    rec.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make(POSES))
    return rec, ctx


def _report(rec, ctx, t, lidar=(), v2i=()):
    ctx.SetTime(t)
    for channel, obstacles in (("lidar", lidar), ("v2i", v2i)):
        rec.GetInputPort(f"obstacles_{channel}").FixValue(ctx, AbstractValue.Make(ObstacleList(tuple(obstacles))))
    rec.ExecuteForcedEvents(ctx)
    return rec.first_found(ctx)


def _at(xy, stamp=0.0, v=(0.0, 0.0), **kw):
    return Obstacle(id=1, name="", source="lidar", stamp=stamp, p_W=tuple(xy), yaw=0.0,
                    half_extents=(0.25, 0.12), v_W=v, **kw)


def test_first_report_per_channel_and_agent_is_kept():
    rec, ctx = _recorder()
    found = _report(rec, ctx, 0.0)
    assert found == {"lidar": [math.inf, math.inf], "v2i": [math.inf, math.inf]}
    # Within footprint radius + match radius of car A (0.7 m off, radius + match = 0.777 m).
    found = _report(rec, ctx, 0.2, lidar=[_at((2.7, 3.0), stamp=0.2)])
    assert found == {"lidar": [0.2, math.inf], "v2i": [math.inf, math.inf]}
    found = _report(rec, ctx, 0.5, lidar=[_at((2.0, 3.0), stamp=0.5)], v2i=[_at((-4.0, 1.2), stamp=0.5)])
    assert found == {"lidar": [0.2, math.inf], "v2i": [math.inf, 0.5]}          # the first time stays
    found = _report(rec, ctx, 0.7, v2i=[_at((2.0, 3.1), stamp=0.7)])
    assert found == {"lidar": [0.2, math.inf], "v2i": [0.7, 0.5]}
    # The output port: channel-major [channel][agent].
    np.testing.assert_array_equal(rec.GetOutputPort("first_found_s").Eval(ctx), [0.2, np.inf, 0.7, 0.5])


def test_reports_that_do_not_lie_on_the_agent_are_not_credited():
    rec, ctx = _recorder()
    far = _at((2.0 + RADIUS + MATCH + 0.02, 3.0), stamp=0.1)              # just beyond the match
    wall = _at((2.0, 3.0), stamp=0.1, static=True)                         # static structure
    found = _report(rec, ctx, 0.1, lidar=[far, wall])
    assert found["lidar"] == [math.inf, math.inf]
    # Within the match radius of an agent but nearer the rover: the rover seeing itself.
    rec = DetectionRecorder(["lidar"], [(CAR_A, 1.0)], EGO, rate_hz=50.0, match_radius_m=MATCH)
    ctx = rec.CreateDefaultContext()
    rec.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make(
        [RigidTransform([0.0, 0.0, 0.0]), RigidTransform([1.2, 0.0, 0.0])]))
    ctx.SetTime(0.1)
    rec.GetInputPort("obstacles_lidar").FixValue(ctx, AbstractValue.Make(ObstacleList((_at((0.5, 0.0)),))))
    rec.ExecuteForcedEvents(ctx)
    assert rec.first_found(ctx)["lidar"] == [math.inf]       # 0.7 m from the car, 0.5 m from the rover


def test_old_reports_are_placed_where_the_agent_is_now():
    # Captured 0.4 s ago 1.2 m behind car A, moving at 3 m/s towards it: predicted on it now.
    rec, ctx = _recorder()
    moving = _at((2.0, 3.0 - 1.2), stamp=0.6, v=(0.0, 3.0))
    assert _report(rec, ctx, 1.0, lidar=[moving])["lidar"][0] == 1.0
    # Same report, velocity not estimated yet: an RC car's pace (4.5 m/s) for its 0.4 s age
    # widens the match to radius + match + 1.8 m; beyond that, not credited.
    rec, ctx = _recorder()
    unknown = _at((2.0, 3.0 - 1.2), stamp=0.6, velocity_known=False)
    assert _report(rec, ctx, 1.0, lidar=[unknown])["lidar"][0] == 1.0
    rec, ctx = _recorder()
    slack = 4.5 * 0.4
    too_far = _at((2.0, 3.0 + (RADIUS + MATCH + slack + 0.05)), stamp=0.6, velocity_known=False)  # away from the rover
    assert _report(rec, ctx, 1.0, lidar=[too_far])["lidar"][0] == math.inf
