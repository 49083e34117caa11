"""Euclidean clusters of a point cloud: DBSCAN with ``min_points`` 2, the obstacle detector's
clustering, computed as the connected components of the eps-neighbour graph (with at most two
points to a core, every point with a neighbour is a core point, so DBSCAN's clusters are exactly
those components and a point with no neighbour is noise).

Open3D's ``cluster_dbscan`` builds every point's neighbour list with a k-d tree: ~30 ms a scan
of ~9,000 voxels here (a fifth of the sensor stack's closed loop). A grid of cells of side
eps / sqrt(3) (each cell connected from the start) and a union-find over neighbouring cells,
compiled with numba, give the same labels (the same numbering too: clusters in the order of
their lowest point index, noise -1; tests/perception/test_euclidean_clusters.py) in ~4 ms."""

from __future__ import annotations

import numba
import numpy as np


def cluster_labels(points: np.ndarray, eps: float) -> np.ndarray:
    """Label per point (N,) int32 of its cluster, -1 for a point with no other within ``eps``:
    what Open3D's ``PointCloud.cluster_dbscan(eps, 2)`` returns for ``points`` (N, 3)."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0, np.int32)
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be > 0, got {eps}")
    return _labels(p, float(eps))


@numba.njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


# Cells of side eps / sqrt(3): any two points of a cell are within eps of each other, so a cell
# is connected from the start, and a pair of cells needs only one linking pair of points (and
# none once they are in one component). A point's neighbours lie within two cells on each axis;
# half of those 124 cells (the other half see this cell as theirs).
_FORWARD = np.array(
    [(dx, dy, dz) for dx in range(-2, 3) for dy in range(-2, 3) for dz in range(-2, 3) if (dx, dy, dz) > (0, 0, 0)],
    np.int64,
)


@numba.njit(cache=True)
def _union(parent, i, j):
    ri, rj = _find(parent, i), _find(parent, j)
    if ri != rj:
        parent[max(ri, rj)] = min(ri, rj)


@numba.njit(cache=True)
def _grid(p, side):
    """Each point's cell (N, 3), the grid's dims, the points in cell order, and per occupied
    cell its key and where its points start in that order."""
    n = p.shape[0]
    cell = np.empty((n, 3), np.int64)
    for k in range(3):
        lo = np.floor(p[:, k].min() / side)
        for i in range(n):
            cell[i, k] = np.int64(np.floor(p[i, k] / side) - lo) + 2  # >= 2: room for a -2 offset
    dims = np.empty(3, np.int64)
    for k in range(3):
        dims[k] = cell[:, k].max() + 3
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(key, kind="mergesort")
    sorted_key = key[order]
    n_cells = 1
    for a in range(1, n):
        n_cells += sorted_key[a] != sorted_key[a - 1]
    cell_key = np.empty(n_cells, np.int64)
    start = np.empty(n_cells + 1, np.int64)
    c = 0
    cell_key[0], start[0] = sorted_key[0], 0
    for a in range(1, n):
        if sorted_key[a] != sorted_key[a - 1]:
            c += 1
            cell_key[c], start[c] = sorted_key[a], a
    start[n_cells] = n
    return cell, dims, order, cell_key, start


@numba.njit(cache=True)
def _labels(p, eps):
    n = p.shape[0]
    side = eps / np.sqrt(3.0) * (1.0 - 1e-12)  # strictly inside: a cell's diagonal < eps
    cell, dims, order, cell_key, start = _grid(p, side)
    n_cells = cell_key.shape[0]
    # Cell key -> occupied cell index: a dense table when the grid is small enough (the usual
    # case: a scan's points within tens of metres), else a binary search.
    total = dims[0] * dims[1] * dims[2]
    dense = total <= 1 << 24
    table = np.full(total if dense else 1, -1, np.int32)
    if dense:
        for c in range(n_cells):
            table[cell_key[c]] = c
    parent = np.arange(n)
    linked = np.zeros(n, np.bool_)
    for c in range(n_cells):  # a cell's points: one component
        first = order[start[c]]
        if start[c + 1] - start[c] > 1:
            for a in range(start[c], start[c + 1]):
                linked[order[a]] = True
                _union(parent, first, order[a])
    eps2 = eps * eps
    forward = _FORWARD
    for c in range(n_cells):
        i0 = order[start[c]]
        for f in range(forward.shape[0]):
            kk = (
                ((cell[i0, 0] + forward[f, 0]) * dims[1] + cell[i0, 1] + forward[f, 1]) * dims[2]
                + cell[i0, 2]
                + forward[f, 2]
            )
            if dense:
                c2 = table[kk]
                if c2 < 0:
                    continue
            else:
                c2 = np.searchsorted(cell_key, kk)
                if c2 >= n_cells or cell_key[c2] != kk:
                    continue
            if _find(parent, i0) == _find(parent, order[start[c2]]):
                continue  # already one component
            done = False
            for a in range(start[c], start[c + 1]):
                i = order[a]
                for b in range(start[c2], start[c2 + 1]):
                    j = order[b]
                    d0, d1, d2 = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                        linked[i] = True
                        linked[j] = True
                        _union(parent, i, j)
                        done = True
                        break
                if done:
                    break
    labels = np.full(n, -1, np.int32)
    label_of_root = np.full(n, -1, np.int32)
    next_label = 0
    for i in range(n):
        if not linked[i]:
            continue
        r = _find(parent, i)
        if label_of_root[r] < 0:
            label_of_root[r] = next_label
            next_label += 1
        labels[i] = label_of_root[r]
    return labels
