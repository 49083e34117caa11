"""Collision geometry of SDFormat models as boxes, read without building a plant: what the
feasibility analysis needs of a world (the walls and objects that hide a lane) and of a vehicle
(its footprint and height).

Every collision geometry becomes an oriented box in the model frame M: its centre, half extents
and yaw about z. Boxes are exact; a z-axis cylinder, a sphere, a capsule or an ellipsoid becomes
its bounding box. A geometry (or link) rolled or pitched becomes the axis-aligned bounding box of
its rotated bounding box. Meshes and ``<include>`` are refused (ValueError naming the element):
the analysis would have to guess their extent.
"""

from __future__ import annotations

import dataclasses as dc
import math
import re
import xml.etree.ElementTree as ET

import numpy as np

from lbdrake.paths import resolve_model_uri

_ANGLE_TOL = 1e-9
# Namespaced tags (``<drake:diffuse_map>``) without their xmlns declaration: renamed before parsing.
_PREFIXED_TAG = re.compile(r"<(/?)([A-Za-z_][\w.-]*):")


@dc.dataclass(frozen=True)
class Box:
    """An oriented box: centre p_MBo (x, y, z), half extents along its own axes, yaw about z."""

    name: str
    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0

    @property
    def z_range(self) -> tuple[float, float]:
        return self.centre[2] - self.half[2], self.centre[2] + self.half[2]

    def corners_xy(self) -> np.ndarray:
        """(4, 2) corners of the footprint in M."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[sx * self.half[0], sy * self.half[1]] for sx in (-1, 1) for sy in (-1, 1)])
        R = np.array([[c, -s], [s, c]])
        return local @ R.T + np.asarray(self.centre[:2])

    def placed(self, x: float, y: float, yaw: float) -> Box:
        """This box of a model placed at (x, y, yaw) in the world."""
        c, s = math.cos(yaw), math.sin(yaw)
        cx, cy, cz = self.centre
        return Box(self.name, (x + c * cx - s * cy, y + s * cx + c * cy, cz), self.half, self.yaw + yaw)


def _floats(text: str | None, n: int, where: str) -> list[float]:
    if text is None:
        return [0.0] * n
    v = [float(t) for t in text.split()]
    if len(v) != n:
        raise ValueError(f"{where}: expected {n} numbers, got {text!r}")
    return v


def _rotation(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), SDFormat's (and Drake's RollPitchYaw) convention."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _pose(element, where: str) -> tuple[np.ndarray, np.ndarray]:
    node = element.find("pose")
    if node is not None and node.get("relative_to"):
        raise ValueError(f"{where}: poses relative_to another frame are not supported")
    v = _floats(node.text if node is not None else None, 6, f"{where} <pose>")
    return np.array(v[:3]), np.array(v[3:])


def _shape_half_extents(geometry, where: str) -> np.ndarray:
    """Half extents of the shape's bounding box in its own frame."""
    for shape in geometry:
        kind = shape.tag
        if kind == "box":
            return 0.5 * np.array(_floats(shape.findtext("size"), 3, f"{where} box size"))
        if kind in ("cylinder", "capsule"):
            r = float(shape.findtext("radius"))
            half_len = 0.5 * float(shape.findtext("length")) + (r if kind == "capsule" else 0.0)
            return np.array([r, r, half_len])
        if kind == "sphere":
            return np.full(3, float(shape.findtext("radius")))
        if kind == "ellipsoid":
            return np.array(_floats(shape.findtext("radii"), 3, f"{where} ellipsoid radii"))
        raise ValueError(f"{where}: {kind} collision geometry is not supported by the analysis")
    raise ValueError(f"{where}: empty <geometry>")


def _box(name: str, p_MG: np.ndarray, R_MG: np.ndarray, half: np.ndarray) -> Box:
    """The box of a shape with half extents ``half`` at pose (p_MG, R_MG) in M."""
    tilted = abs(R_MG[2, 2] - 1.0) > _ANGLE_TOL
    if not tilted:
        return Box(name, tuple(map(float, p_MG)), tuple(map(float, half)), math.atan2(R_MG[1, 0], R_MG[0, 0]))
    extent = np.abs(R_MG) @ half  # axis-aligned bounding box of the rotated box
    return Box(name, tuple(map(float, p_MG)), tuple(map(float, extent)), 0.0)


def read_boxes(sdf_text: str, where: str = "sdf") -> list[Box]:
    """The collision boxes of the first model of an SDFormat text, in the model frame, named
    ``link/collision``."""
    root = ET.fromstring(_PREFIXED_TAG.sub(r"<\1\2_", sdf_text))
    model = root.find("model") if root.tag == "sdf" else root
    if model is None:
        raise ValueError(f"{where}: no <model>")
    if model.find("include") is not None:
        raise ValueError(f"{where}: <include> is not supported by the analysis")
    boxes = []
    for link in model.findall("link"):
        link_where = f"{where}: link {link.get('name')}"
        p_ML, rpy_L = _pose(link, link_where)
        R_ML = _rotation(rpy_L)
        for col in link.findall("collision"):
            col_where = f"{link_where} collision {col.get('name')}"
            p_LG, rpy_G = _pose(col, col_where)
            half = _shape_half_extents(col.find("geometry"), col_where)
            boxes.append(
                _box(f"{link.get('name')}/{col.get('name')}", p_ML + R_ML @ p_LG, R_ML @ _rotation(rpy_G), half)
            )
    return boxes


def model_boxes(uri: str) -> list[Box]:
    """The collision boxes of a model file (``package://lbdrake/...`` or a path)."""
    path = resolve_model_uri(uri)
    return read_boxes(path.read_text(), where=str(uri))


@dc.dataclass(frozen=True)
class BodyExtent:
    """A vehicle's collision bounding box in its body frame B (x forward, z up, origin on the
    ground): what the builder calls half_length (``front_m``, origin to front) and half_width."""

    front_m: float  # body origin to the front
    rear_m: float  # body origin to the rear
    half_width_m: float
    centre_y_m: float  # lateral offset of the footprint's centre
    bottom_m: float
    top_m: float

    @property
    def length_m(self) -> float:
        return self.front_m + self.rear_m

    @staticmethod
    def of(boxes: list[Box]) -> BodyExtent:
        if not boxes:
            raise ValueError("a vehicle without collision geometry has no extent")
        xy = np.concatenate([b.corners_xy() for b in boxes])
        z = np.array([b.z_range for b in boxes])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        return BodyExtent(
            front_m=float(hi[0]),
            rear_m=float(-lo[0]),
            half_width_m=float(0.5 * (hi[1] - lo[1])),
            centre_y_m=float(0.5 * (hi[1] + lo[1])),
            bottom_m=float(z[:, 0].min()),
            top_m=float(z[:, 1].max()),
        )
