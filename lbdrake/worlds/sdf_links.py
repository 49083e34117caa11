"""SDFormat links as data, and their text: what the generated worlds are made of.

A ``Link`` is a named body of a static world model, placed at ``xyz`` with a yaw about z, that
carries collision and visual geometries (boxes and z-axis cylinders, offset without rotation in
the link frame). ``mirrored`` reflects it in the x-z plane (y -> -y): boxes and cylinders are
symmetric, so the reflection only moves them. ``model_sdf`` writes the links as one static
model, in the format of the hand-written worlds (models/blind_corner.sdf)."""

import dataclasses as dc
import math

# Colours and textures of scripts/generate_worlds.py (the hand-written worlds).
WALL_COLOUR = "0.75 0.72 0.65 1.0"
GROUND_COLOUR = "0.45 0.45 0.47 1.0"
POLE_COLOUR = "0.2 0.2 0.2 1.0"
GRID_COLOUR = "0.95 0.95 0.95 1.0"
CAR_COLOUR = "0.1 0.25 0.8 1.0"
GROUND_TILE_M = 6.0
GROUND_TILE_THICKNESS_M = 0.1


@dc.dataclass(frozen=True)
class Geometry:
    role: str  # "collision" or "visual"
    name: str
    shape: tuple  # ("box", size_x, size_y, size_z) or ("cylinder", radius, length)
    xyz: tuple = (0.0, 0.0, 0.0)  # offset in the link frame
    colour: str | None = None  # visual only
    texture: str | None = None  # visual only: models/textures/<texture>.png

    def mirrored(self) -> "Geometry":
        x, y, z = self.xyz
        return dc.replace(self, xyz=(x, _negate(y), z))


@dc.dataclass(frozen=True)
class Link:
    name: str
    xyz: tuple
    geometries: tuple
    yaw: float = 0.0
    has_pose: bool = True  # False: no <pose> element (the link sits at the model origin)

    def mirrored(self) -> "Link":
        x, y, z = self.xyz
        return dc.replace(
            self, xyz=(x, _negate(y), z), yaw=_negate(self.yaw), geometries=tuple(g.mirrored() for g in self.geometries)
        )

    def footprint_corners(self) -> list[tuple[float, float]]:
        """World-frame (x, y) corners of the boxes and of the squares around the cylinders."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        corners = []
        for g in self.geometries:
            hx, hy = (g.shape[1] / 2, g.shape[2] / 2) if g.shape[0] == "box" else (g.shape[1], g.shape[1])
            for sx in (-hx, hx):
                for sy in (-hy, hy):
                    px, py = g.xyz[0] + sx, g.xyz[1] + sy
                    corners.append((self.xyz[0] + c * px - s * py, self.xyz[1] + s * px + c * py))
        return corners


def _negate(v: float) -> float:
    return -v + 0.0  # + 0.0: a mirrored 0 is written "0.0", not "-0.0"


def box_link(
    name: str,
    centre,
    size,
    colour: str = WALL_COLOUR,
    texture: str | None = "concrete",
    collision: bool = True,
    yaw: float = 0.0,
) -> Link:
    """A link holding one box (a wall, a ground tile), centred on the link origin."""
    shape = ("box", *map(float, size))
    geoms = ((Geometry("collision", "collision", shape),) if collision else ()) + (
        Geometry("visual", "visual", shape, colour=colour, texture=texture),
    )
    return Link(name, tuple(map(float, centre)), geoms, yaw=yaw)


def cylinder_link(name: str, centre, radius: float, length: float, colour: str) -> Link:
    shape = ("cylinder", float(radius), float(length))
    return Link(
        name,
        tuple(map(float, centre)),
        (Geometry("collision", "collision", shape), Geometry("visual", "visual", shape, colour=colour)),
    )


def ground_links(half_extent_m: float) -> list[Link]:
    """Visual-only textured tiles (no collision: the vehicles ride on planar joints) covering the
    square |x|, |y| <= half_extent_m, top face at z = 0."""
    n = int(round(2 * half_extent_m / GROUND_TILE_M))
    links = []
    for i in range(n):
        for j in range(n):
            x = -half_extent_m + GROUND_TILE_M * (i + 0.5)
            y = -half_extent_m + GROUND_TILE_M * (j + 0.5)
            links.append(
                box_link(
                    f"ground_{len(links)}",
                    (x, y, -GROUND_TILE_THICKNESS_M / 2),
                    (GROUND_TILE_M, GROUND_TILE_M, GROUND_TILE_THICKNESS_M),
                    GROUND_COLOUR,
                    "asphalt",
                    collision=False,
                )
            )
    return links


def _number(v: float) -> str:
    # Rounded to 1e-12 m (rad): sums like 6.0 + 0.3 - 6.0 are written as designed (0.3).
    return repr(round(float(v), 12) + 0.0)


def _shape_sdf(shape: tuple) -> str:
    if shape[0] == "box":
        return f"<box><size>{' '.join(map(_number, shape[1:]))}</size></box>"
    return f"<cylinder><radius>{_number(shape[1])}</radius><length>{_number(shape[2])}</length></cylinder>"


def _geometry_sdf(g: Geometry) -> str:
    pose = "" if g.xyz == (0.0, 0.0, 0.0) else f"<pose>{' '.join(map(_number, g.xyz))} 0 0 0</pose>"
    body = f"<geometry>{_shape_sdf(g.shape)}</geometry>"
    if g.role == "visual":
        tex = f"<drake:diffuse_map>package://lbdrake/textures/{g.texture}.png</drake:diffuse_map>" if g.texture else ""
        body += f"<material><diffuse>{g.colour}</diffuse>{tex}</material>"
    return f'      <{g.role} name="{g.name}">{pose}{body}</{g.role}>\n'


def link_sdf(link: Link) -> str:
    pose = f"<pose>{' '.join(map(_number, link.xyz))} 0 0 {_number(link.yaw)}</pose>" if link.has_pose else ""
    return f'    <link name="{link.name}">{pose}\n' + "".join(map(_geometry_sdf, link.geometries)) + "    </link>\n"


def model_sdf(name: str, comment: str, links: list[Link]) -> str:
    """One static model holding ``links``; ``comment`` goes in an XML comment on top."""
    safe = comment.replace("--", "- -")
    return (
        f'<?xml version="1.0"?>\n<!-- {safe} -->\n<sdf version="1.9">\n  <model name="{name}">\n'
        f"    <static>true</static>\n" + "".join(map(link_sdf, links)) + "  </model>\n</sdf>\n"
    )
