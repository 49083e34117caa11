"""Surface samples of SceneGraph shapes (what the oracle and the footprints of bodies are made of)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import Box, Cylinder
from pydrake.math import RigidTransform


def shape_samples(shape, X_BG: RigidTransform, spacing: float) -> np.ndarray:
    """Points on the surface of a collision shape, in the body frame: corners, edges and a grid
    over the faces no coarser than ``spacing``."""
    if isinstance(shape, Box):
        half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
        axes = [np.linspace(-h, h, max(2, int(math.ceil(2 * h / spacing)) + 1)) for h in half]
        pts = []
        for k in range(3):
            i, j = [a for a in range(3) if a != k]
            ui, uj = np.meshgrid(axes[i], axes[j], indexing="ij")
            for sgn in (-1.0, 1.0):
                p = np.zeros((ui.size, 3))
                p[:, i], p[:, j], p[:, k] = ui.ravel(), uj.ravel(), sgn * half[k]
                pts.append(p)
        p_G = np.unique(np.concatenate(pts), axis=0) * 0.999  # a hair inside the surface
    elif isinstance(shape, Cylinder):
        r, h = shape.radius(), shape.length()
        n = max(8, int(math.ceil(2 * math.pi * r / spacing)))
        zs = np.linspace(-h / 2, h / 2, max(2, int(math.ceil(h / spacing)) + 1))
        th = np.linspace(0, 2 * math.pi, n, endpoint=False)
        T, Z = np.meshgrid(th, zs, indexing="ij")
        p_G = 0.999 * np.stack([r * np.cos(T.ravel()), r * np.sin(T.ravel()), Z.ravel()], axis=1)
    else:
        # Spheres, capsules, ellipsoids, meshes, convex hulls: sampled on the triangle mesh the ray
        # caster uses (lbdrake/geometry/scene_raycaster.py), so both see the same surface.
        p_G = _mesh_samples(shape, spacing)
    return (X_BG.rotation().matrix() @ p_G.T).T + X_BG.translation()


def _mesh_samples(shape, spacing: float) -> np.ndarray:
    """Points on a shape's triangle mesh no farther apart than ``spacing`` (deterministic: the
    vertices and a barycentric grid over every triangle), a hair inside the surface."""
    from lbdrake.geometry.scene_raycaster import shape_to_open3d

    mesh = shape_to_open3d(shape)
    v = np.asarray(mesh.vertices, float)
    pts = [v]
    for tri in np.asarray(mesh.triangles):
        a, b, c = v[tri]
        n = int(math.ceil(max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c)) / spacing))
        if n <= 1:
            continue
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        u, w = i[keep] / n, j[keep] / n
        pts.append(a + np.outer(u, b - a) + np.outer(w, c - a))
    p = np.unique(np.round(np.concatenate(pts), 9), axis=0)
    centre = v.mean(axis=0)
    return centre + 0.999 * (p - centre)
