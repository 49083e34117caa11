"""The obstacle detector's Euclidean clustering (perception/euclidean_clusters.py) is DBSCAN with
two points to a core: the same labels as Open3D's cluster_dbscan, numbering included."""

import numpy as np
import open3d as o3d
import pytest

from lbdrake.perception.euclidean_clusters import cluster_labels


def _open3d(points, eps):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(cloud.cluster_dbscan(eps, 2, print_progress=False))


def test_the_labels_are_open3d_dbscans_on_random_clouds():
    rng = np.random.default_rng(7)
    for _ in range(60):
        n, k = int(rng.integers(1, 2500)), int(rng.integers(1, 8))
        centres = rng.uniform(-12, 12, (k, 3))
        pts = centres[rng.integers(0, k, n)] + rng.normal(0, rng.uniform(0.05, 1.0), (n, 3))
        eps = float(rng.uniform(0.05, 0.6))
        np.testing.assert_array_equal(cluster_labels(pts, eps), _open3d(pts, eps))


def test_a_wall_and_a_box_a_gap_apart():
    # Points on a grid 0.1 m apart: a wall (y = 0) and a box whose near face is 0.35 m or 0.25 m
    # from it. eps 0.3: two clusters, then one; a lone far point is noise.
    g = np.arange(0.0, 2.0, 0.1)
    wall = np.array([(x, 0.0, z) for x in g for z in g[:10]])
    for gap, clusters in ((0.35, 2), (0.25, 1)):
        box = np.array([(x, gap + y, z) for x in g[5:10] for y in g[:4] for z in g[:5]])
        pts = np.vstack([wall, box, [[10.0, 10.0, 0.0]]])
        labels = cluster_labels(pts, 0.3)
        assert labels[-1] == -1
        assert len(set(labels[:-1])) == clusters and labels.min() >= -1
        np.testing.assert_array_equal(labels, _open3d(pts, 0.3))


def test_edge_cases():
    assert cluster_labels(np.zeros((0, 3)), 0.3).shape == (0,)
    assert list(cluster_labels(np.zeros((1, 3)), 0.3)) == [-1]
    assert list(cluster_labels(np.zeros((2, 3)), 0.3)) == [0, 0]  # duplicates
    assert list(cluster_labels(np.array([[0, 0, 0], [0.31, 0, 0]]), 0.3)) == [-1, -1]
    # Negative and large coordinates, a chain that links cells across the grid.
    chain = np.array([[-50.0 + 0.25 * k, 80.0, -3.0] for k in range(40)])
    assert set(cluster_labels(chain, 0.3)) == {0}
    with pytest.raises(ValueError):
        cluster_labels(chain, 0.0)
