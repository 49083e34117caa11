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


@pytest.mark.parametrize("cones", [False, True])
def test_segments_see_a_moving_frame_where_a_scene_holding_it_at_their_pose_does(cones):
    # Segment k's rays see the mover at X_k; the reference welds it at X_k into a static scene
    # (cast by Open3D directly, no culling or frame change) and casts that segment alone. It
    # fails if the bounding-sphere cull drops a ray that hits, or a ray or normal is
    # transformed wrongly.
    sg, moving = _scene()
    inspector = sg.model_inspector()
    rc = SceneRaycaster(inspector, static_poses={})
    rng = np.random.default_rng(3)
    n_seg, per_seg = 12, 400
    poses = [
        RigidTransform(RotationMatrix.MakeZRotation(rng.uniform(-3, 3)), [rng.uniform(1, 3), rng.uniform(-1, 1), 0.0])
        for _ in range(n_seg)
    ]
    # Each segment fans around the direction of its mover, from an origin of its own.
    origins = rng.uniform(-0.5, 0.5, (n_seg, 3))
    axes = np.array([X.translation() for X in poses]) - origins
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    d = axes[:, None, :] + rng.normal(0.0, 0.15, (n_seg, per_seg, 3))
    d /= np.linalg.norm(d, axis=2)[:, :, None]
    rays = np.concatenate([np.broadcast_to(origins[:, None, :], d.shape), d], axis=2).reshape(-1, 6)
    rays = np.ascontiguousarray(rays, dtype=np.float32)
    seg_start = np.arange(n_seg + 1) * per_seg
    X_WF = {moving: np.array([X.GetAsMatrix4() for X in poses])}
    segment_cones = None
    if cones:
        half = np.array([np.arccos(np.clip(d[k] @ axes[k], -1, 1)).max() for k in range(n_seg)])
        segment_cones = (axes, half)
    hits = rc.cast_prepared(rays.copy(), seg_start, X_WF, segment_cones=segment_cones)
    on_mover = 0
    for k, X in enumerate(poses):
        welded = SceneRaycaster(inspector, static_poses={moving: X})
        lo, hi = seg_start[k], seg_start[k + 1]
        ref = welded.cast(rays[lo:hi, :3], rays[lo:hi, 3:])
        np.testing.assert_allclose(hits.t_hit[lo:hi], ref.t_hit, rtol=1e-5, atol=1e-5)
        names = [rc.geometries[g].name if g >= 0 else None for g in hits.geometry[lo:hi]]
        assert names == [welded.geometries[g].name if g >= 0 else None for g in ref.geometry]
        np.testing.assert_allclose(hits.normal_W[lo:hi], ref.normal_W, atol=1e-5)
        on_mover += names.count("mover_box")
    assert on_mover > 0.2 * n_seg * per_seg  # the fans do hit the mover, from every side
