"""The obstacle merger through its ports: every channel's obstacles on one list, in channel order,
ids and sources kept apart."""

from pydrake.common.value import AbstractValue

from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.perception.obstacle_merger import ObstacleMerger


def _ob(id, source, x):
    return Obstacle(id=id, name="", source=source, stamp=0.5, p_W=(x, 0.0), yaw=0.0, half_extents=(0.2, 0.1))


def test_channels_are_merged_in_order_and_ids_and_sources_kept_apart():
    merger = ObstacleMerger(["onboard", "v2i"])
    ctx = merger.CreateDefaultContext()
    # The same id from two sources is two obstacles: the controller keys them by (source, id).
    onboard = ObstacleList((_ob(7, "lidar", 1.0), _ob(1_000_003, "lidar", 6.0)))
    v2i = ObstacleList((_ob(7, "camera", 2.0),))
    merger.GetInputPort("obstacles_onboard").FixValue(ctx, AbstractValue.Make(onboard))
    merger.GetInputPort("obstacles_v2i").FixValue(ctx, AbstractValue.Make(v2i))
    merged = list(merger.GetOutputPort("obstacles").Eval(ctx))
    assert merged == [*onboard, *v2i]  # unchanged, onboard first
    assert [(o.source, o.id) for o in merged] == [("lidar", 7), ("lidar", 1_000_003), ("camera", 7)]


def test_an_empty_channel_adds_nothing_and_an_input_change_shows_at_once():
    merger = ObstacleMerger(["a", "b", "c"])
    ctx = merger.CreateDefaultContext()
    assert [merger.get_input_port(i).get_name() for i in range(3)] == ["obstacles_a", "obstacles_b", "obstacles_c"]
    for name in ("a", "b", "c"):
        merger.GetInputPort(f"obstacles_{name}").FixValue(ctx, AbstractValue.Make(ObstacleList()))
    assert len(merger.GetOutputPort("obstacles").Eval(ctx)) == 0
    b = ObstacleList((_ob(3, "stereo", 4.0),))
    merger.GetInputPort("obstacles_b").FixValue(ctx, AbstractValue.Make(b))
    assert list(merger.GetOutputPort("obstacles").Eval(ctx)) == list(b)
