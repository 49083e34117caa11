"""Ray casting against SceneGraph geometry returns the analytic ranges."""

import math

import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    Capsule,
    Cylinder,
    GeometryFrame,
    GeometryInstance,
    HalfSpace,
    PerceptionProperties,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix

from lbdrake.geometry.scene_raycaster import SceneRaycaster


def _scene():
    sg = SceneGraph()
    src = sg.RegisterSource("test")
    world = sg.world_frame_id()

    def add(shape, X, name, frame=world):
        gid = sg.RegisterGeometry(src, frame, GeometryInstance(X, shape, name))
        sg.AssignRole(src, gid, PerceptionProperties())
        return gid

    add(Box(1.0, 2.0, 3.0), RigidTransform([5.0, 0.0, 0.0]), "box")  # near face x = 4.5
    add(Cylinder(0.5, 2.0), RigidTransform([0.0, 6.0, 0.0]), "cylinder")  # axis z
    add(Sphere(0.25), RigidTransform([-3.0, 0.0, 0.0]), "sphere")
    add(Capsule(0.2, 1.0), RigidTransform(RotationMatrix.MakeXRotation(math.pi / 2), [0.0, -4.0, 0.0]), "capsule")
    add(HalfSpace(), RigidTransform([0.0, 0.0, -1.0]), "ground")
    moving = sg.RegisterFrame(src, GeometryFrame("mover"))
    add(Box(0.4, 0.4, 0.4), RigidTransform(), "mover_box", frame=moving)
    return sg, moving


def test_analytic_ranges_to_box_cylinder_sphere_capsule_and_ground():
    sg, moving = _scene()
    inspector = sg.model_inspector()
    rc = SceneRaycaster(inspector, static_poses={})
    X_moving = RigidTransform(RotationMatrix.MakeZRotation(0.3), [0.0, 0.0, 5.0])
    dirs = np.array(
        [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, -1], [0, 0, 1], [math.cos(0.1), math.sin(0.1), 0.0]]
    )
    hits = rc.cast(np.zeros((1, 3)), dirs, {moving: X_moving})
    expected = [4.5, 5.5, 2.75, 4.0 - 0.2 - 0.5, 1.0, 4.8, None]
    for t, e in zip(hits.t_hit[:6], expected[:6]):
        assert t == pytest.approx(e, abs=1e-3)
    # An oblique ray onto the box face x = 4.5.
    assert hits.t_hit[6] == pytest.approx(4.5 / math.cos(0.1), abs=1e-3)
    names = [rc.geometries[g].name for g in hits.geometry[:6]]
    assert names == ["box", "cylinder", "sphere", "capsule", "ground", "mover_box"]
    np.testing.assert_allclose(hits.normal_W[0], [-1, 0, 0], atol=1e-5)


def test_moving_frame_is_cast_at_its_current_pose_and_misses_are_infinite():
    sg, moving = _scene()
    rc = SceneRaycaster(sg.model_inspector(), static_poses={})
    up = np.array([[0.0, 0.0, 1.0], [0.3, 0.3, math.sqrt(1 - 0.18)]])
    far = rc.cast(np.zeros((1, 3)), up, {moving: RigidTransform([0.0, 0.0, 2.0])})
    assert far.t_hit[0] == pytest.approx(1.8, abs=1e-3)
    assert math.isinf(far.t_hit[1]) and far.geometry[1] == -1
    gone = rc.cast(np.zeros((1, 3)), up, {moving: RigidTransform([10.0, 10.0, 2.0])})
    assert math.isinf(gone.t_hit[0])


def test_missing_pose_for_a_moving_frame_is_an_error():
    sg, _ = _scene()
    rc = SceneRaycaster(sg.model_inspector(), static_poses={})
    with pytest.raises(KeyError):
        rc.cast(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), {})


def test_a_mesh_file_is_read_for_ray_casting_at_its_scale(tmp_path):
    # A unit right tetrahedron written as OBJ, scaled by 2: 4 faces, vertices at 0 and 2 m.
    from pydrake.geometry import Mesh

    from lbdrake.geometry.scene_raycaster import shape_to_open3d

    obj = tmp_path / "tet.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    m = shape_to_open3d(Mesh(str(obj), 2.0))
    assert len(m.triangles) == 4
    assert np.allclose(np.asarray(m.vertices).max(axis=0), [2.0, 2.0, 2.0])
