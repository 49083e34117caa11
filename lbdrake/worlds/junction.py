"""Junctions as data: a typed ``JunctionConfig`` generates the SDFormat world of a blind-corner
junction, with the data a scenario needs about it (the rover's path, the hidden approaches,
each cross arm's agent path, the pole camera's pose and its calibration grid).

The frame (metres, z up). The origin is where the rover's path meets the blind-corner line;
the rover drives +x along y = 0. The blind-corner line x = 0 is the near edge of the cross road,
which spans x in [0, cross_road_width_m]. The rover's road spans y in [setback_m -
rover_road_width_m, setback_m]: its inside edge, on the hidden side, is ``setback_m`` from the
rover's path. With ``hidden_side: left`` (seed 003) the hidden arm of the cross road is at +y;
``right`` mirrors everything (y -> -y: walls, lanes, paths, camera, grid, parked cars).

Described for the left side:

- arms: the rover's approach (x < 0, walls from x = -approach_length_m), the ``hidden`` cross arm
  (y > setback_m) and, for T and X, the ``opposite`` cross arm (y < setback_m -
  rover_road_width_m); an X also continues the rover's road beyond the cross road (x >
  cross_road_width_m, for approach_length_m). The cross arms' side walls end at |y| = arm_length_m.
- corners that ``occluded_corners`` can wall, with a wall along each road as in
  models/blind_corner.sdf (an L's outside corner: the rover road's only): ``inside``
  (approach/hidden arm: the blind corner, its vertex at (0, setback_m)), ``outside``
  (approach/opposite arm) and, for X, ``far_inside`` and ``far_outside``. Walls stand on the
  ground, wall_height_m high, wall_thickness_m thick, their faces on the road edges.
- the far side: for T and L a ``far_wall`` at x = cross_road_width_m (its face) spanning |y| <=
  far_wall_half_length_m (an L: from its ``closed_arm_wall``, which closes the missing opposite
  arm, to +far_wall_half_length_m).
- lanes: the agents' lane is ``lane_offset_m`` from the blind-corner line (the cross road's
  lane nearest the rover); the approaches run along it from the rover's path out into each
  listed arm to |y| = lane_length_m; an agent path starts at its arm's mouth (arc length 0 at the
  corner line, so a scenario's negative start_s_m is the distance before it) and crosses the
  rover's path (an L's turns into the rover's road, on the lane lane_offset_m from its outside edge).

Seed 003's blind corner (models/blind_corner.sdf) is a T: the rover's road ends at a cross road
that runs through on both sides, closed on the far side by the wall the onboard-only rover
stops for. The defaults reproduce it. The ground is 6 m textured tiles about the origin,
covering every link; the pole camera stands at the junction's outer corner (far side, opposite
arm), the calibration grid lies on the cross road.
"""

import dataclasses as dc
import hashlib
import math
import os
import sys
from pathlib import Path

from lbdrake.errors import ScenarioError
from lbdrake.worlds.calibration_grid import CalibrationGrid, grid_link
from lbdrake.worlds.sdf_links import (
    CAR_COLOUR,
    GROUND_TILE_M,
    POLE_COLOUR,
    Geometry,
    Link,
    box_link,
    cylinder_link,
    ground_links,
    model_sdf,
)

# Part of the cache key: bump it whenever the generated text changes for the same config.
GENERATOR_VERSION = "junction-1"
# A scenario's ``world:`` that means "generate it from the scenario's ``junction`` config".
GENERATED_WORLD = "junction"
KINDS = ("L", "T", "X")
SIDES = ("left", "right")
CORNERS = {
    "L": ("inside", "outside"),
    "T": ("inside", "outside"),
    "X": ("inside", "outside", "far_inside", "far_outside"),
}
ARMS = {"L": ("hidden",), "T": ("hidden", "opposite"), "X": ("hidden", "opposite")}
APPROACH_NAMES = {"hidden": "cross_road", "opposite": "cross_road_opposite"}
POLE_RADIUS_M = 0.05
# The rover's default path ends this short of the far wall (or of the X's road end).
PATH_END_CLEARANCE_M = 0.5
# models/parked_car.sdf's two boxes: (name, centre in the body frame, size).
PARKED_CAR_BOXES = (("lower_body", (0.0, 0.0, 0.5), (4.4, 1.8, 0.8)), ("cabin", (-0.2, 0.0, 1.175), (2.4, 1.6, 0.55)))


# (No ``from __future__ import annotations`` in this module: Drake's YAML loader reads the field
# types of the config below as written.)
@dc.dataclass
class JunctionConfig:
    """A blind-corner junction (frame and names: the module's docstring). Defaults: seed 003."""

    kind: str = "T"  # L, T or X
    hidden_side: str = "left"  # the hidden arm is on the rover's left (+y) or right (-y)
    rover_road_width_m: float = 6.0
    cross_road_width_m: float = 6.0
    # From the rover's path to its road's inside edge, the face of the inside-corner wall.
    setback_m: float = 0.75
    occluded_corners: list[str] = dc.field(default_factory=lambda: ["inside", "outside"])
    wall_height_m: float = 2.0
    wall_thickness_m: float = 0.3
    approach_length_m: float = 15.0  # the rover road's walls start at x = -approach_length_m
    arm_length_m: float = 15.1  # the cross arms' side walls end at |y| = arm_length_m
    far_wall: bool = True  # T and L only
    far_wall_half_length_m: float = 15.0
    lane_offset_m: float = 1.75  # the agents' lane, from the blind-corner line
    lane_length_m: float = 12.0  # approaches and agent paths reach |y| = lane_length_m
    approach_arms: list[str] = dc.field(default_factory=lambda: ["hidden"])
    approach_height_m: float = 0.15  # the phantom agent of the occlusion monitor (RC car)
    parked_cars: list[list[float]] = dc.field(default_factory=list)  # [x, y, yaw_deg] each
    camera_height_m: float = 2.5  # the pole's height, and the camera's
    # The pole from the junction's outer corner (cross_road_width_m, setback_m - rover_road_width_m).
    camera_pole_offset_m: list[float] = dc.field(default_factory=lambda: [-0.4, 0.45])
    camera_bracket_m: list[float] = dc.field(default_factory=lambda: [-0.15, 0.15])  # camera from pole axis
    # Where the camera looks (on the ground), from the inside corner's vertex (0, setback_m).
    camera_look_at_offset_m: list[float] = dc.field(default_factory=lambda: [0.8, 1.25])
    grid_origin_m: list[float] = dc.field(default_factory=lambda: [0.0, -1.5])  # smallest x, y
    grid_size_m: float = 3.0
    grid_points: int = 7

    def validate(self, prefix: str = "junction") -> None:
        """Raises ScenarioError naming the field when the junction does not close."""
        _check_choices(self, prefix)
        _check_sizes(self, prefix)
        _check_lengths(self, prefix)
        _check_placements(self, prefix)


@dc.dataclass
class Approach:
    """A hidden approach: the fields of perception's ApproachConfig (``ApproachConfig(**asdict(a))``)."""

    name: str
    lane: list[list[float]]  # from the conflict point on the rover's path outwards
    height_m: float


@dc.dataclass
class CameraPose:
    """The fields of PoleCameraConfig's pose."""

    position: list[float]
    look_at: list[float]


@dc.dataclass
class GeneratedJunction:
    config: JunctionConfig
    sdf: str
    rover_path: list[list[float]]
    approaches: list[Approach]  # the arms listed in config.approach_arms
    agent_paths: dict[str, list[list[float]]]  # every cross arm: "hidden", "opposite"
    camera: CameraPose
    grid: CalibrationGrid
    links: list[Link]

    def pole_camera_fields(self) -> dict:
        """PoleCameraConfig fields: dc.replace(camera_config, **pole_camera_fields())."""
        return {
            "position": list(self.camera.position),
            "look_at": list(self.camera.look_at),
            "grid_origin": list(self.grid.origin),
            "grid_size_m": self.grid.size_m,
            "grid_points": self.grid.points,
        }


# --------------------------------------------------------------------------------------------
# Validation


def _fail(prefix: str, field: str, why: str):
    raise ScenarioError(f"field '{prefix}.{field}': {why}")


def _check_choices(c: JunctionConfig, prefix: str) -> None:
    if c.kind not in KINDS:
        _fail(prefix, "kind", f"unknown junction kind {c.kind!r}; one of {', '.join(KINDS)}")
    if c.hidden_side not in SIDES:
        _fail(prefix, "hidden_side", f"unknown side {c.hidden_side!r}; one of {', '.join(SIDES)}")
    for field, allowed, what in (
        ("occluded_corners", CORNERS[c.kind], "corner"),
        ("approach_arms", ARMS[c.kind], "arm"),
    ):
        names = getattr(c, field)
        for n in names:
            if n not in allowed:
                _fail(prefix, field, f"{n!r} is not a {what} of an {c.kind} junction; one of {', '.join(allowed)}")
        if len(set(names)) != len(names):
            _fail(prefix, field, f"repeated {what} in {names}")
    if c.far_wall and c.kind == "X":
        _fail(prefix, "far_wall", "an X junction has no far side to close (the rover's road goes on)")


def _finite_positive(c: JunctionConfig, prefix: str, fields) -> None:
    for f in fields:
        v = getattr(c, f)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            _fail(prefix, f, f"must be > 0, got {v!r}")


def _check_sizes(c: JunctionConfig, prefix: str) -> None:
    _finite_positive(
        c,
        prefix,
        (
            "rover_road_width_m",
            "cross_road_width_m",
            "wall_height_m",
            "wall_thickness_m",
            "approach_length_m",
            "arm_length_m",
            "far_wall_half_length_m",
            "lane_length_m",
            "approach_height_m",
            "camera_height_m",
            "grid_size_m",
        ),
    )
    if not 0 < c.setback_m < c.rover_road_width_m:
        _fail(
            prefix,
            "setback_m",
            f"the rover's path must lie inside its road: 0 < setback_m < "
            f"rover_road_width_m ({c.rover_road_width_m}), got {c.setback_m!r}",
        )
    if not 0 < c.lane_offset_m < c.cross_road_width_m:
        _fail(
            prefix,
            "lane_offset_m",
            f"the lane must lie inside the cross road: 0 < lane_offset_m < "
            f"cross_road_width_m ({c.cross_road_width_m}), got {c.lane_offset_m!r}",
        )
    if isinstance(c.grid_points, bool) or not isinstance(c.grid_points, int) or c.grid_points < 3:
        _fail(prefix, "grid_points", f"at least 3 per side for a homography, got {c.grid_points!r}")


def _reach(c: JunctionConfig) -> float:
    """How far the junction (the rover's road) extends from the rover's path into the cross arms."""
    return c.setback_m if c.kind == "L" else max(c.setback_m, c.rover_road_width_m - c.setback_m)


def _check_lengths(c: JunctionConfig, prefix: str) -> None:
    reach = _reach(c)
    if c.arm_length_m <= reach + c.wall_thickness_m:
        _fail(
            prefix,
            "arm_length_m",
            f"the cross arms must reach beyond the junction and its walls "
            f"(> {reach + c.wall_thickness_m:g} m), got {c.arm_length_m}",
        )
    if not reach < c.lane_length_m <= c.arm_length_m:
        _fail(
            prefix,
            "lane_length_m",
            f"the lanes must leave the junction and stay in the arms: "
            f"{reach:g} < lane_length_m <= arm_length_m ({c.arm_length_m}), got {c.lane_length_m}",
        )
    if c.kind == "L" and c.lane_length_m > c.approach_length_m:
        _fail(
            prefix,
            "lane_length_m",
            f"an L's agent path turns into the rover's road: at most "
            f"approach_length_m ({c.approach_length_m}), got {c.lane_length_m}",
        )
    if c.far_wall and c.far_wall_half_length_m < reach:
        _fail(
            prefix,
            "far_wall_half_length_m",
            f"the far wall must close the junction (>= {reach:g} m), got {c.far_wall_half_length_m}",
        )


def _check_xy(prefix: str, field: str, v, n: int = 2) -> None:
    if len(v) != n or not all(isinstance(t, (int, float)) and math.isfinite(t) for t in v):
        _fail(prefix, field, f"expected {n} finite numbers, got {v!r}")


def _check_placements(c: JunctionConfig, prefix: str) -> None:
    for f in ("camera_pole_offset_m", "camera_bracket_m", "camera_look_at_offset_m", "grid_origin_m"):
        _check_xy(prefix, f, getattr(c, f))
    for i, pose in enumerate(c.parked_cars):
        _check_xy(prefix, f"parked_cars[{i}]", pose, 3)
    ox, oy = c.grid_origin_m
    y_low = c.setback_m - c.rover_road_width_m if c.kind == "L" else -c.arm_length_m
    if ox < 0 or ox + c.grid_size_m > c.cross_road_width_m or oy < y_low or oy + c.grid_size_m > c.arm_length_m:
        _fail(
            prefix,
            "grid_origin_m",
            f"the {c.grid_size_m} m grid at {c.grid_origin_m} leaves the cross road "
            f"(x in [0, {c.cross_road_width_m}], y in [{y_low:g}, {c.arm_length_m}])",
        )


# --------------------------------------------------------------------------------------------
# Geometry (in the frame of a left-hand junction; mirrored at the end for the right)


def _wall(name: str, x0: float, x1: float, y0: float, y1: float, c: JunctionConfig) -> Link:
    """A wall filling x in [x0, x1], y in [y0, y1], standing on the ground."""
    h = c.wall_height_m
    return box_link(name, ((x0 + x1) / 2, (y0 + y1) / 2, h / 2), (x1 - x0, y1 - y0, h))


def _near_corner_walls(c: JunctionConfig) -> list[Link]:
    """The approach's walls. A cross-road wall starts at the middle of its rover-road wall, so
    the corner is closed."""
    t, y_in, y_out = c.wall_thickness_m, c.setback_m, c.setback_m - c.rover_road_width_m
    walls = []
    if "inside" in c.occluded_corners:
        walls.append(_wall("inside_corner_wall_along_rover_road", -c.approach_length_m, 0.0, y_in, y_in + t, c))
        walls.append(_wall("inside_corner_wall_along_cross_road", -t, 0.0, y_in + t / 2, c.arm_length_m, c))
    if "outside" in c.occluded_corners:
        walls.append(_wall("outside_wall_along_rover_road", -c.approach_length_m, 0.0, y_out - t, y_out, c))
        if c.kind != "L":
            walls.append(_wall("outside_wall_along_cross_road", -t, 0.0, -c.arm_length_m, y_out - t / 2, c))
    return walls


def _far_side_walls(c: JunctionConfig) -> list[Link]:
    """An L's closed arm, the far wall (T, L), or the far corners' walls (X)."""
    t, w, y_in, y_out = c.wall_thickness_m, c.cross_road_width_m, c.setback_m, c.setback_m - c.rover_road_width_m
    walls = []
    if c.kind == "L":
        walls.append(_wall("closed_arm_wall", 0.0, w, y_out - t, y_out, c))
    if c.far_wall:
        y0 = y_out - t if c.kind == "L" else -c.far_wall_half_length_m
        walls.append(_wall("far_wall", w, w + t, y0, c.far_wall_half_length_m, c))
    end = w + c.approach_length_m
    if "far_inside" in c.occluded_corners:
        walls.append(_wall("far_inside_corner_wall_along_rover_road", w, end, y_in, y_in + t, c))
        walls.append(_wall("far_inside_corner_wall_along_cross_road", w, w + t, y_in + t / 2, c.arm_length_m, c))
    if "far_outside" in c.occluded_corners:
        walls.append(_wall("far_outside_wall_along_rover_road", w, end, y_out - t, y_out, c))
        walls.append(_wall("far_outside_wall_along_cross_road", w, w + t, -c.arm_length_m, y_out - t / 2, c))
    return walls


def _parked_car(k: int, pose) -> Link:
    x, y, yaw_deg = map(float, pose)
    geoms = []
    for name, centre, size in PARKED_CAR_BOXES:
        geoms.append(Geometry("collision", f"{name}_collision", ("box", *size), centre))
        geoms.append(Geometry("visual", name, ("box", *size), centre, colour=CAR_COLOUR, texture="speckle"))
    return Link(f"parked_car_{k}", (x, y, 0.0), tuple(geoms), yaw=math.radians(yaw_deg))


def _r(v: float) -> float:
    """A sum of config values, rounded to 1e-12 m: 5.45, not 5.449999999999999."""
    return round(float(v), 12) + 0.0


def _pole_xy(c: JunctionConfig) -> tuple[float, float]:
    return (
        _r(c.cross_road_width_m + c.camera_pole_offset_m[0]),
        _r(c.setback_m - c.rover_road_width_m + c.camera_pole_offset_m[1]),
    )


def _camera(c: JunctionConfig) -> CameraPose:
    px, py = _pole_xy(c)
    bx, by = c.camera_bracket_m
    lx, ly = c.camera_look_at_offset_m
    return CameraPose(
        position=[_r(px + bx), _r(py + by), float(c.camera_height_m)], look_at=[float(lx), _r(c.setback_m + ly), 0.0]
    )


def _agent_paths(c: JunctionConfig) -> dict[str, list[list[float]]]:
    d, lane, y_in, y_out = c.lane_offset_m, c.lane_length_m, c.setback_m, c.setback_m - c.rover_road_width_m
    if c.kind == "L":
        y_turn = _r(y_out + d)
        return {"hidden": [[d, y_in], [d, y_turn], [-lane, y_turn]]}
    return {"hidden": [[d, y_in], [d, -lane]], "opposite": [[d, y_out], [d, lane]]}


def _approaches(c: JunctionConfig) -> list[Approach]:
    sign = {"hidden": 1.0, "opposite": -1.0}
    return [
        Approach(
            APPROACH_NAMES[arm],
            [[c.lane_offset_m, 0.0], [c.lane_offset_m, sign[arm] * c.lane_length_m]],
            float(c.approach_height_m),
        )
        for arm in c.approach_arms
    ]


def _rover_path(c: JunctionConfig) -> list[list[float]]:
    end = c.cross_road_width_m + (c.approach_length_m if c.kind == "X" else 0.0) - PATH_END_CLEARANCE_M
    return [[0.0, 0.0], [_r(end), 0.0]]


def _ground_half_extent(c: JunctionConfig, links: list[Link]) -> float:
    """The tiles cover the roads' ends and every link, in whole tiles about the origin."""
    far_x = c.cross_road_width_m + (c.approach_length_m if c.kind == "X" else c.wall_thickness_m)
    pts = [(-c.approach_length_m, 0.0), (far_x, c.arm_length_m), (0.0, -c.arm_length_m)]
    pts += [p for link in links for p in link.footprint_corners()]
    extent = max(abs(v) for p in pts for v in p)
    return GROUND_TILE_M * math.ceil(extent / GROUND_TILE_M - 1e-9)


def _mirror(points: list[list[float]]) -> list[list[float]]:
    return [[p[0], -p[1] + 0.0, *p[2:]] for p in points]


def _comment(c: JunctionConfig) -> str:
    return (
        f"Generated by lbdrake.worlds.junction ({GENERATOR_VERSION}); do not edit.\n"
        f"     {c.kind} junction, hidden arm {c.hidden_side}; rover road {float(c.rover_road_width_m)} m wide, cross road "
        f"{float(c.cross_road_width_m)} m; inside wall face {float(c.setback_m)} m from the rover's path.\n"
        "     World frame: origin where the rover's path (y = 0, driving +x) meets the blind-corner line\n"
        "     x = 0 (the cross road's near edge); z up."
    )


def generate(config: JunctionConfig) -> GeneratedJunction:
    """The junction's SDF text and its scenario data (validated first)."""
    config.validate()
    c = config
    links = _near_corner_walls(c) + _far_side_walls(c) + [_parked_car(k, p) for k, p in enumerate(c.parked_cars)]
    px, py = _pole_xy(c)
    links.append(
        cylinder_link("camera_pole", (px, py, c.camera_height_m / 2), POLE_RADIUS_M, c.camera_height_m, POLE_COLOUR)
    )
    grid = CalibrationGrid((float(c.grid_origin_m[0]), float(c.grid_origin_m[1])), float(c.grid_size_m), c.grid_points)
    links.append(grid_link(grid))
    links = ground_links(_ground_half_extent(c, links)) + links
    camera, rover_path, approaches, agent_paths = _camera(c), _rover_path(c), _approaches(c), _agent_paths(c)
    if c.hidden_side == "right":
        links = [k.mirrored() for k in links]
        grid = grid.mirrored()
        camera = CameraPose(_mirror([camera.position])[0], _mirror([camera.look_at])[0])
        rover_path = _mirror(rover_path)
        approaches = [dc.replace(a, lane=_mirror(a.lane)) for a in approaches]
        agent_paths = {arm: _mirror(p) for arm, p in agent_paths.items()}
    return GeneratedJunction(
        config=c,
        sdf=model_sdf("junction", _comment(c), links),
        rover_path=rover_path,
        approaches=approaches,
        agent_paths=agent_paths,
        camera=camera,
        grid=grid,
        links=links,
    )


def sight_line_reach_m(config: JunctionConfig, sensor_xy, lane_x: float) -> float:
    """How far from the rover's path (|y|) a sensor at ``sensor_xy`` (world frame, lower than
    the walls) sees along the line x = lane_x > 0 of the hidden arm, past the inside corner's
    vertex (0, setback): the line from the sensor through the vertex. Infinite when the inside
    corner has no walls or the sensor is at or past the blind-corner line."""
    x0 = float(sensor_xy[0])
    y0 = float(sensor_xy[1]) * (1.0 if config.hidden_side == "left" else -1.0)
    if "inside" not in config.occluded_corners or x0 >= 0.0:
        return math.inf
    if y0 >= config.setback_m:
        raise ValueError(f"sensor at {tuple(sensor_xy)} is not on the rover's road")
    return y0 + (config.setback_m - y0) * (lane_x - x0) / (-x0)


# --------------------------------------------------------------------------------------------
# The cache: one file per config content


def cache_dir() -> Path:
    """``$LBDRAKE_CACHE/worlds`` (default ``~/.cache/lbdrake/worlds``), beside the prior maps."""
    return Path(os.environ.get("LBDRAKE_CACHE", Path.home() / ".cache" / "lbdrake")) / "worlds"


def world_file(config: JunctionConfig) -> Path:
    """The junction's SDF file in the cache, named by the hash of its own text (generating it
    takes under a millisecond, so it is generated every time and the cache cannot go stale);
    a cached file whose text differs (edited, truncated) is rewritten, and that is said."""
    config.validate()
    sdf = generate(config).sdf
    path = cache_dir() / f"{hashlib.sha256(sdf.encode()).hexdigest()[:20]}.sdf"
    if path.is_file():
        try:
            if path.read_text() == sdf:
                return path
        except (OSError, UnicodeDecodeError):
            pass
        print(
            f"warning: generated world cache {path}: its text is not what the generator writes; rewriting it",
            file=sys.stderr,
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    # A name of this process's own: two workers writing the same world must not share it.
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp")
    tmp.write_text(sdf)
    os.replace(tmp, path)
    return path
    path.parent.mkdir(parents=True, exist_ok=True)
    # A name of this process's own: two workers writing the same world must not share it.
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp")
    tmp.write_text(generate(config).sdf)
    os.replace(tmp, path)
    return path
