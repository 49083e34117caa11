"""The pole camera's calibration grid (seed 003 §2.5) as world data: the grid a world draws on
its floor (link ``calibration_grid``: thin white lines ``grid_line_x_<i>`` at constant x and
``grid_line_y_<i>`` at constant y), written by ``grid_link`` and read back from any SDF by
``read_calibration_grid``, so that the camera is calibrated on the grid the world shows."""

import dataclasses as dc
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from lbdrake.errors import ScenarioError
from lbdrake.worlds.sdf_links import GRID_COLOUR, Geometry, Link

GRID_LINE_WIDTH_M = 0.02
GRID_LINE_THICKNESS_M = 0.002
GRID_LINK = "calibration_grid"


@dc.dataclass(frozen=True)
class CalibrationGrid:
    """A square grid of ``points`` x ``points`` line crossings on the floor: ``origin`` is its
    corner with the smallest x and y, ``size_m`` its side (the fields of PoleCameraConfig's
    ``grid_origin``, ``grid_size_m``, ``grid_points``)."""

    origin: tuple[float, float]
    size_m: float
    points: int

    def lines(self) -> tuple[np.ndarray, np.ndarray]:
        """The x of the lines at constant x, the y of the lines at constant y."""
        steps = np.linspace(0.0, self.size_m, self.points)
        return self.origin[0] + steps, self.origin[1] + steps

    def xy(self) -> np.ndarray:
        """(points², 2) crossings, x-major."""
        xs, ys = self.lines()
        return np.array([(x, y) for x in xs for y in ys])

    def mirrored(self) -> "CalibrationGrid":
        """The grid reflected in y -> -y (the same square, reached from its new smallest-y corner)."""
        return dc.replace(self, origin=(self.origin[0], -(self.origin[1] + self.size_m) + 0.0))


def grid_link(grid: CalibrationGrid) -> Link:
    """The grid's lines as visual-only boxes of one link at the model origin, line i of each
    family at origin + i * size / (points - 1)."""
    step = grid.size_m / (grid.points - 1)
    ox, oy = map(float, grid.origin)
    z = GRID_LINE_THICKNESS_M / 2
    geoms = []
    for i in range(grid.points):
        geoms.append(
            Geometry(
                "visual",
                f"grid_line_x_{i}",
                ("box", GRID_LINE_WIDTH_M, grid.size_m, GRID_LINE_THICKNESS_M),
                (ox + step * i, oy + grid.size_m / 2, z),
                colour=GRID_COLOUR,
            )
        )
        geoms.append(
            Geometry(
                "visual",
                f"grid_line_y_{i}",
                ("box", grid.size_m, GRID_LINE_WIDTH_M, GRID_LINE_THICKNESS_M),
                (ox + grid.size_m / 2, oy + step * i, z),
                colour=GRID_COLOUR,
            )
        )
    return Link(GRID_LINK, (0.0, 0.0, 0.0), tuple(geoms), has_pose=False)


def _floats(text: str | None, n: int) -> list[float]:
    return [float(t) for t in text.split()] if text else [0.0] * n


def _line_positions(link, family: str, axis: int, offset: float) -> list[float]:
    out = []
    for v in link.findall("visual"):
        if v.get("name", "").startswith(f"grid_line_{family}_"):
            out.append(_floats(v.findtext("pose"), 6)[axis] + offset)
    return sorted(out)


def read_calibration_grid(sdf: str | Path) -> CalibrationGrid | None:
    """The grid drawn by the ``calibration_grid`` link of an SDF file (a Path) or text (a str);
    None when the world draws none. Raises ScenarioError when its lines do not form a square
    grid of evenly spaced lines."""
    where = str(sdf) if isinstance(sdf, Path) else "the world"
    text = sdf.read_text() if isinstance(sdf, Path) else sdf
    # Drake's extension elements (<drake:...>) use a prefix the files do not declare.
    root = ET.fromstring(text.replace("<drake:", "<drake_").replace("</drake:", "</drake_"))
    link = next((k for k in root.iter("link") if k.get("name") == GRID_LINK), None)
    if link is None:
        return None
    lx, ly = _floats(link.findtext("pose"), 6)[:2]
    xs, ys = _line_positions(link, "x", 0, lx), _line_positions(link, "y", 1, ly)
    if len(xs) < 2 or len(xs) != len(ys):
        raise ScenarioError(f"{where}: calibration_grid has {len(xs)} x lines and {len(ys)} y lines")
    size = xs[-1] - xs[0]
    even = np.allclose(np.diff(xs), size / (len(xs) - 1), atol=1e-9) and np.allclose(
        np.diff(ys), size / (len(ys) - 1), atol=1e-9
    )
    if not (even and math.isclose(ys[-1] - ys[0], size, abs_tol=1e-9)):
        raise ScenarioError(f"{where}: calibration_grid's lines are not a square grid of even spacing")
    return CalibrationGrid(origin=(xs[0], ys[0]), size_m=size, points=len(xs))
