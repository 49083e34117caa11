"""The prior map (lbdrake/mapping/prior_map.py): surface samples of a known world, the ground
around the structure only, the cache, and the check that it covers the rover's path."""

import math

import numpy as np
import pytest
from map_scenes import WALL_CENTRE, WALL_SIZE, wall_and_tile_inspector

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.errors import ScenarioError
from lbdrake.mapping.prior_map import PriorMapConfig, build_prior_map
from lbdrake.scenario import load_scenario

GARAGE = SCENARIOS / "parking_garage.yaml"


def _split(prior):
    """(ground points, normals, structure points, normals): the ground faces up at z = 0 (the
    wall's bottom face is at z = 0 too, facing down)."""
    ground = (prior.points[:, 2] < 1e-9) & (prior.normals[:, 2] > 0.5)
    return prior.points[ground], prior.normals[ground], prior.points[~ground], prior.normals[~ground]


def test_structure_points_lie_on_its_surfaces_and_the_ground_only_around_it():
    cfg = PriorMapConfig(use_cache=False)
    prior = build_prior_map(wall_and_tile_inspector(), {}, cfg)
    g_pts, g_nrm, w_pts, w_nrm = _split(prior)
    # Points are drawn on the surfaces and voxel-averaged in cells of 0.7 x resolution: none can
    # be further from the surface than half that cell's diagonal (at an edge, where two faces mix).
    tol = 0.7 * cfg.resolution_m * math.sqrt(3) / 2
    half = WALL_SIZE / 2
    d_out = np.abs(w_pts - WALL_CENTRE) - half  # per axis: > 0 outside, < 0 inside
    assert np.all(d_out.max(axis=1) <= 1e-9)  # nothing outside the wall's box
    assert np.all(d_out.max(axis=1) >= -tol)  # nothing deeper inside than the tolerance
    # Each of the six faces is sampled.
    for axis in range(3):
        for sign in (-1, 1):
            on_face = np.abs(w_pts[:, axis] - (WALL_CENTRE[axis] + sign * half[axis])) < 1e-9
            assert on_face.sum() >= 5, f"face {'-+'[sign > 0]}{'xyz'[axis]} is not in the map"
    # Away from the edges, the long faces' normals point out of the wall.
    interior = (np.abs(w_pts[:, 0]) < half[0] - 0.2) & (np.abs(w_pts[:, 2] - WALL_CENTRE[2]) < half[2] - 0.2)
    side = np.sign(w_pts[interior, 1] - WALL_CENTRE[1])
    np.testing.assert_allclose(w_nrm[interior], np.c_[np.zeros_like(side), side, np.zeros_like(side)], atol=1e-6)
    # The ground: its upward face only, within ground_margin_m of the structure, not all 20 x 20 m.
    assert len(g_pts) > 0
    np.testing.assert_allclose(g_nrm, np.tile([0.0, 0.0, 1.0], (len(g_nrm), 1)), atol=1e-6)
    lo, hi = WALL_CENTRE[:2] - half[:2] - cfg.ground_margin_m, WALL_CENTRE[:2] + half[:2] + cfg.ground_margin_m
    assert np.all(g_pts[:, :2] >= lo - 1e-9) and np.all(g_pts[:, :2] <= hi + 1e-9)
    assert g_pts[:, 0].min() < lo[0] + 0.5 and g_pts[:, 0].max() > hi[0] - 0.5  # ... but all of that


def test_ground_resolution_sets_the_ground_density():
    """One sample per resolution^2, voxel-filtered at 0.7 x resolution: doubling the spacing
    leaves a quarter of the ground points (the filter merges the same fraction at both)."""
    # A 6 m margin maps 16 x 12.2 m of ground: ~2200 and ~540 points, whose Poisson scatter
    # puts a relative SD of sqrt(1/2200 + 1/540) = 5 % on the ratio; 15 % is 3 of those.
    fine = _split(
        build_prior_map(
            wall_and_tile_inspector(), {}, PriorMapConfig(ground_resolution_m=0.3, ground_margin_m=6.0, use_cache=False)
        )
    )
    coarse = _split(
        build_prior_map(
            wall_and_tile_inspector(), {}, PriorMapConfig(ground_resolution_m=0.6, ground_margin_m=6.0, use_cache=False)
        )
    )
    ratio = len(fine[0]) / len(coarse[0])
    assert ratio == pytest.approx(4.0, rel=0.15)
    assert len(fine[2]) == len(coarse[2])  # the structure does not depend on it


def test_map_is_cached_by_geometry_and_settings(tmp_path, monkeypatch):
    monkeypatch.setenv("LBDRAKE_CACHE", str(tmp_path))
    cfg = PriorMapConfig()
    first = build_prior_map(wall_and_tile_inspector(), {}, cfg)
    assert (tmp_path / "maps" / f"{first.key}.npz").is_file()
    again = build_prior_map(wall_and_tile_inspector(), {}, cfg)
    assert again.key == first.key
    np.testing.assert_array_equal(again.points, first.points)
    np.testing.assert_array_equal(again.normals, first.normals)
    other_settings = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig(resolution_m=0.2))
    moved_wall = build_prior_map(wall_and_tile_inspector(WALL_CENTRE + [0.5, 0.0, 0.0]), {}, cfg)
    assert len({first.key, other_settings.key, moved_wall.key}) == 3
    assert len(list((tmp_path / "maps").glob("*.npz"))) == 3


def test_covers_is_the_bounding_box_with_a_margin():
    prior = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig(use_cache=False))
    lo, hi = prior.bounds
    assert prior.covers((lo[0], hi[1])) and prior.covers(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2))
    assert not prior.covers((hi[0] + 0.5, lo[1]))
    assert prior.covers((hi[0] + 0.5, lo[1]), margin=0.5)


def test_map_that_does_not_cover_the_path_is_rejected_before_the_run():
    with pytest.raises(ScenarioError, match="prior_map.*does not cover"):
        # Inside the world (its ground reaches y -36) but beyond the map (structures + ground margin).
        build(load_scenario(GARAGE, "garage_drive", ["ego.path: [[-22.0, -2.0], [40.0, -33.0]]"]))
