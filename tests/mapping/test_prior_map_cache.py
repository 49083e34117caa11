"""The prior map's cache cannot lie (lbdrake/mapping/prior_map.py): its key follows the geometry's
content (a mesh file's bytes too) and the settings, and a cached file that was altered or cannot
be read is detected by its checksum, rebuilt, and said so on stderr."""

import dataclasses as dc

import numpy as np
import pytest
from map_scenes import wall_and_tile_inspector

from lbdrake.mapping import prior_map
from lbdrake.mapping.prior_map import PriorMapConfig, build_prior_map, prior_map_key

# The world of tests/map_scenes.py: a 4 x 0.2 x 2 m wall on a 20 x 20 m ground tile.
TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LBDRAKE_CACHE", str(tmp_path))
    return tmp_path / "maps"


def _no_sampling(monkeypatch):
    """From here on a map can only come from the cache."""

    def fail(*_):
        raise AssertionError("the map was sampled again")

    monkeypatch.setattr(prior_map, "_sample_map", fail)


def test_an_unchanged_setup_hits_the_cache_silently(cache, monkeypatch, capsys):
    first = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig())
    assert (cache / f"{first.key}.npz").is_file()
    _no_sampling(monkeypatch)
    again = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig())
    assert again.key == first.key
    np.testing.assert_array_equal(again.points, first.points)
    np.testing.assert_array_equal(again.normals, first.normals)
    assert capsys.readouterr().err == ""


def _shift_points(path, dx):
    """Rewrites the cached file with its points moved by dx along x, its stored checksum kept:
    still a readable .npz with every array in place."""
    with np.load(path) as d:
        arrays = dict(d)
    arrays["points"] = arrays["points"] + [dx, 0.0, 0.0]
    np.savez_compressed(path, **arrays)


def _flip_bytes(path):
    data = bytearray(path.read_bytes())
    for i in range(len(data) // 2, len(data) // 2 + 16):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "tamper, reason",
    [
        (lambda p: _shift_points(p, 0.3), "checksum does not match"),
        (_flip_bytes, "unreadable"),
        (lambda p: p.write_bytes(p.read_bytes()[:100]), "unreadable"),
    ],
)
def test_a_tampered_cache_file_is_detected_and_rebuilt(cache, capsys, tamper, reason):
    fresh = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig(use_cache=False))
    first = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig())
    path = cache / f"{first.key}.npz"
    tamper(path)
    capsys.readouterr()
    rebuilt = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig())
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and str(path) in err[0] and reason in err[0] and "rebuilding" in err[0]
    # The map used is the world's, not the tampered one ...
    np.testing.assert_array_equal(rebuilt.points, fresh.points)
    np.testing.assert_array_equal(rebuilt.normals, fresh.normals)
    # ... and the file is whole again: the next build reads it without a word.
    again = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig())
    np.testing.assert_array_equal(again.points, fresh.points)
    assert capsys.readouterr().err == ""


def test_a_cache_file_under_another_key_is_not_used(cache, capsys):
    first = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig())
    other_key = prior_map_key(wall_and_tile_inspector(), {}, PriorMapConfig(resolution_m=0.2))
    (cache / f"{first.key}.npz").rename(cache / f"{other_key}.npz")
    coarse = build_prior_map(wall_and_tile_inspector(), {}, PriorMapConfig(resolution_m=0.2))
    err = capsys.readouterr().err
    assert f"written for key '{first.key}'" in err
    assert len(coarse.points) < len(first.points)  # sampled at its own resolution


def test_the_key_follows_the_mesh_files_content_and_every_setting(tmp_path):
    mesh = tmp_path / "part.obj"
    mesh.write_text(TRIANGLE)
    key = prior_map_key(wall_and_tile_inspector(mesh_file=mesh), {}, PriorMapConfig())
    assert prior_map_key(wall_and_tile_inspector(mesh_file=mesh), {}, PriorMapConfig()) == key
    # The cache switch does not change the map, so not the key either.
    assert prior_map_key(wall_and_tile_inspector(mesh_file=mesh), {}, PriorMapConfig(use_cache=False)) == key
    # Same name, same shape parameters, other vertices.
    mesh.write_text(TRIANGLE.replace("v 1 0 0", "v 1.3 0 0"))
    edited = prior_map_key(wall_and_tile_inspector(mesh_file=mesh), {}, PriorMapConfig())
    assert edited != key
    # Each setting of the map (doubled, one at a time) gives a key of its own.
    names = [f.name for f in dc.fields(PriorMapConfig) if f.name != "use_cache"]
    default = PriorMapConfig()
    inspector = wall_and_tile_inspector(mesh_file=mesh)
    keys = {prior_map_key(inspector, {}, dc.replace(default, **{n: 2 * getattr(default, n)})) for n in names}
    assert len(names) == 4 and len(keys | {edited}) == len(names) + 1
