"""The calibration grid as world data (lbdrake/worlds/calibration_grid.py): written as line
visuals, read back from any SDF, so that the pole camera is calibrated on the grid a world draws."""

import numpy as np
import pytest

from conftest import MODELS
from lbdrake.errors import ScenarioError
from lbdrake.worlds.calibration_grid import CalibrationGrid, grid_link, read_calibration_grid
from lbdrake.worlds.sdf_links import model_sdf


def test_reads_the_grid_blind_corner_sdf_draws():
    # Seed 003 §2.5 as models/blind_corner.sdf draws it: x 0..3, y -1.5..1.5, 7 x 7 points.
    grid = read_calibration_grid(MODELS / "blind_corner.sdf")
    assert grid == CalibrationGrid((0.0, -1.5), 3.0, 7)
    xs, ys = grid.lines()
    np.testing.assert_allclose(xs, [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ys, [-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5], rtol=0, atol=1e-12)
    assert grid.xy().shape == (49, 2)


@pytest.mark.parametrize("grid", [CalibrationGrid((0.5, -2.0), 2.4, 5), CalibrationGrid((-1.0, 3.0), 4.0, 9)])
def test_a_written_grid_reads_back(grid):
    text = model_sdf("g", "test", [grid_link(grid)])
    back = read_calibration_grid(text)
    assert back.points == grid.points
    np.testing.assert_allclose([*back.origin, back.size_m], [*grid.origin, grid.size_m], rtol=0, atol=1e-12)


def test_mirrored_grid_covers_the_mirrored_points():
    grid = CalibrationGrid((0.5, -1.0), 3.0, 7)
    mirrored = grid.mirrored()
    assert mirrored.origin == (0.5, -2.0) and mirrored.size_m == 3.0
    a = sorted(map(tuple, np.round(grid.xy() * [1.0, -1.0], 9)))
    assert a == sorted(map(tuple, np.round(mirrored.xy(), 9)))


def test_a_world_without_a_grid_has_none_and_a_broken_grid_is_named():
    assert read_calibration_grid(MODELS / "parking_garage.sdf") is None
    text = model_sdf("g", "test", [grid_link(CalibrationGrid((0.0, 0.0), 3.0, 7))])
    start = text.index('<visual name="grid_line_y_6"')
    broken = text[:start] + text[text.index("</visual>", start) + len("</visual>") :]
    with pytest.raises(ScenarioError, match="calibration_grid has 7 x lines and 6 y lines"):
        read_calibration_grid(broken)
