"""The cameras' scene graph: a copy of every perception geometry of the plant's, posed as the
plant's scene graph poses it, while the plant's scene graph has no renderer to keep posed."""

import numpy as np
import pytest
from pydrake.geometry import GeometrySet, Role

from lbdrake.builder import build
from lbdrake.geometry.camera_scene import RENDERER
from lbdrake.paths import DIAGRAMS_DIR
from lbdrake.scenario import load_scenario


@pytest.fixture(scope="module")
def built():
    # Connected: the stereo camera on the rover and the rendered pole camera.
    s = load_scenario(DIAGRAMS_DIR / "blind_corner.yaml", "condition_3", ["policy: connected"])
    return build(s)


def _queries(b, rover_xy_yaw, car_xy_yaw):
    ctx = b.diagram.CreateDefaultContext()
    plant_ctx = b.plant.GetMyMutableContextFromRoot(ctx)
    b.ego.joint.set_pose(plant_ctx, rover_xy_yaw[:2], rover_xy_yaw[2])
    b.agents[0].joint.set_pose(plant_ctx, car_xy_yaw[:2], car_xy_yaw[2])
    cameras = b.world.camera_scene(None)
    main = b.scene_graph.get_query_output_port().Eval(b.scene_graph.GetMyContextFromRoot(ctx))
    copy = cameras.scene_graph.get_query_output_port().Eval(cameras.scene_graph.GetMyContextFromRoot(ctx))
    return cameras, main, copy


def test_only_the_camera_scene_has_a_renderer(built):
    cameras = built.world.camera_scene(None)
    assert built.scene_graph.RendererCount() == 0
    assert cameras.scene_graph.RendererCount() == 1 and cameras.scene_graph.HasRenderer(RENDERER)
    for name in ("stereo_left", "stereo_right", "pole_camera"):
        cam = built.diagram.GetSubsystemByName(name)
        port = cam.query_object_input_port()
        assert built.diagram.connection_map()[(cam, port.get_index())][0] is cameras.scene_graph


def test_every_perception_geometry_is_copied_where_the_plant_puts_it(built):
    # The rover and the RC car somewhere else than at the start, turned: the copies follow them.
    cameras, main, copy = _queries(built, (1.3, -0.4, 0.7), (4.2, 2.9, -2.1))
    inspector = built.scene_graph.model_inspector()
    perception = inspector.GetGeometryIds(GeometrySet(inspector.GetAllGeometryIds()), Role.kPerception)
    assert set(cameras.copies) == set(perception) and len(perception) > 40
    copied = cameras.scene_graph.model_inspector()
    moved = 0
    for gid, cid in cameras.copies.items():
        X_main, X_copy = main.GetPoseInWorld(gid).GetAsMatrix4(), copy.GetPoseInWorld(cid).GetAsMatrix4()
        assert np.array_equal(X_main, X_copy), inspector.GetName(gid)
        assert repr(copied.GetShape(cid)) == repr(inspector.GetShape(gid))
        a, b = inspector.GetPerceptionProperties(gid), copied.GetPerceptionProperties(cid)
        for group in a.GetGroupNames():
            assert a.GetPropertiesInGroup(group).keys() == b.GetPropertiesInGroup(group).keys()
            for name, value in a.GetPropertiesInGroup(group).items():
                assert repr(b.GetProperty(group, name)) == repr(value.get_value())
        moved += not np.allclose(X_main[:2, 3], 0.0) and inspector.GetFrameId(gid) != inspector.world_frame_id()
    # Static geometry is anchored there (posed once); only the vehicles' frames are posed.
    dynamic = copied.GetGeometryIds(GeometrySet(copied.GetAllGeometryIds()), Role.kPerception)
    anchored = [c for c in dynamic if copied.GetFrameId(c) == copied.world_frame_id()]
    rover_and_car = {built.plant.GetBodyFrameIdOrThrow(v.body.index()) for v in [built.ego] + list(built.agents)}
    n_vehicle = sum(1 for g in perception if inspector.GetFrameId(g) in rover_and_car)
    assert len(dynamic) - len(anchored) == n_vehicle > 0
    assert moved > 0


def test_a_camera_frame_that_is_not_a_moving_body_is_refused(built):
    cameras = built.world.camera_scene(None)
    inspector = built.scene_graph.model_inspector()
    static_frame = next(f for f in built.world.static_poses if f != inspector.world_frame_id())
    with pytest.raises(KeyError, match="not a moving body's frame"):
        cameras.frame_id(static_frame)
