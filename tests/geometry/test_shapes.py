"""Surface samples of every SceneGraph shape an agent or object may be made of."""

import numpy as np
import pytest
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Sphere
from pydrake.math import RigidTransform, RollPitchYaw

from lbdrake.geometry.shapes import shape_samples


def test_capsule_samples_lie_on_its_surface_and_cover_it():
    r, length, spacing = 0.2, 1.3, 0.05
    p = shape_samples(Capsule(r, length), RigidTransform(), spacing)
    # Within the capsule: distance to the axis segment at most the radius (the ray-cast mesh is
    # a cylinder and two spheres, so some samples lie on the spheres' inner halves: harmless, as
    # they can never be seen); most on the surface.
    z = np.clip(p[:, 2], -length / 2, length / 2)
    d = np.linalg.norm(p - np.column_stack([np.zeros_like(z), np.zeros_like(z), z]), axis=1)
    assert np.all(d <= r) and np.mean(d >= r * 0.97) > 0.5
    assert p[:, 2].min() == pytest.approx(-(length / 2 + r), abs=0.01)
    # Coverage: every point of a fine grid on the cylinder part has a sample within the spacing.
    th, zz = np.meshgrid(np.linspace(0, 2 * np.pi, 60), np.linspace(-0.6, 0.6, 20))
    q = np.column_stack([r * np.cos(th.ravel()), r * np.sin(th.ravel()), zz.ravel()])
    nearest = np.min(np.linalg.norm(q[:, None, :] - p[None, ::3, :], axis=2), axis=1)
    assert nearest.max() < spacing * 1.5


def test_ellipsoid_samples_satisfy_its_equation_and_follow_the_pose():
    a, b, c = 0.3, 0.2, 0.8
    X = RigidTransform(RollPitchYaw(0.0, 0.0, 0.7), [1.0, 2.0, 0.5])
    p = shape_samples(Ellipsoid(a, b, c), X, 0.05)
    local = (p - X.translation()) @ X.rotation().matrix()
    f = (local[:, 0] / a) ** 2 + (local[:, 1] / b) ** 2 + (local[:, 2] / c) ** 2
    assert np.all(f <= 1.0) and np.all(f > 0.93)


@pytest.mark.parametrize("shape", [Box(0.4, 0.2, 0.1), Cylinder(0.1, 0.5), Sphere(0.3)])
def test_the_exact_samplers_stay_inside_their_shapes(shape):
    p = shape_samples(shape, RigidTransform(), 0.05)
    if isinstance(shape, Box):
        assert np.all(np.abs(p) <= np.array([0.2, 0.1, 0.05]))
    elif isinstance(shape, Cylinder):
        assert np.all(np.hypot(p[:, 0], p[:, 1]) <= 0.1) and np.all(np.abs(p[:, 2]) <= 0.25)
    else:
        assert np.all(np.linalg.norm(p, axis=1) <= 0.3)
