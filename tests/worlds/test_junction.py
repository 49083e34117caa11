"""Junctions as data (lbdrake/worlds/junction.py): the default config reproduces seed 003's
hand-written blind corner geometry for geometry; mirroring, the L/T/X kinds, the setback and the
sight line follow from the frame the module documents; the cache is keyed by content; a
junction that does not close names its field."""

import dataclasses as dc
import math
import os

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.geometry import Box, Cylinder, GeometrySet, Role
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from conftest import DIAGRAMS, MODELS
from lbdrake.errors import ScenarioError
from lbdrake.geometry.bodies import static_body_poses
from lbdrake.geometry.camera import camera_rotation, project
from lbdrake.geometry.scene_raycaster import SceneRaycaster
from lbdrake.paths import add_lbdrake_package
from lbdrake.perception.occlusion_monitor import ApproachConfig
from lbdrake.worlds import junction
from lbdrake.worlds.calibration_grid import CalibrationGrid, read_calibration_grid
from lbdrake.worlds.junction import JunctionConfig, generate, sight_line_reach_m, world_file

TOL = 1e-9
M = np.diag([1.0, -1.0, 1.0])  # the reflection y -> -y


def _parse(sdf):
    """(plant, scene_graph) of one SDF (a Path or text) with the lbdrake package known."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    if isinstance(sdf, str):
        parser.AddModelsFromString(sdf, "sdf")
    else:
        parser.AddModels(str(sdf))
    plant.Finalize()
    return plant, scene_graph


def _shape(shape):
    if isinstance(shape, Box):
        return "box", np.array([shape.width(), shape.depth(), shape.height()])
    if isinstance(shape, Cylinder):
        return "cylinder", np.array([shape.radius(), shape.length()])
    raise AssertionError(f"unexpected shape {type(shape).__name__}")


def _geometries(sdf, role=Role.kProximity) -> dict:
    """(link, geometry) -> (shape type, sizes, X_WG as 4 x 4) of every geometry with ``role``."""
    plant, scene_graph = _parse(sdf)
    inspector = scene_graph.model_inspector()
    ctx = plant.CreateDefaultContext()
    out = {}
    for gid in inspector.GetGeometryIds(GeometrySet(inspector.GetAllGeometryIds()), role):
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
        X_WG = plant.EvalBodyPoseInWorld(ctx, body) @ inspector.GetPoseInFrame(gid)
        out[(body.name(), inspector.GetName(gid).split("::")[-1])] = (
            *_shape(inspector.GetShape(gid)),
            X_WG.GetAsMatrix4(),
        )
    return out


def _assert_same_geometry(a: dict, b: dict):
    assert sorted(a) == sorted(b)
    for key in a:
        (ta, sa, Xa), (tb, sb, Xb) = a[key], b[key]
        assert ta == tb, key
        np.testing.assert_allclose(sa, sb, rtol=0, atol=TOL, err_msg=str(key))
        np.testing.assert_allclose(Xa, Xb, rtol=0, atol=TOL, err_msg=str(key))


def _walls(g) -> set:
    return {link for (link, _) in _geometries(g.sdf) if link != "camera_pole"}


# --------------------------------------------------------------------------------------------
# Seed 003: the defaults are models/blind_corner.sdf


def test_default_junction_reproduces_blind_corner_sdf():
    g = generate(JunctionConfig())
    seed_world = MODELS / "blind_corner.sdf"
    _assert_same_geometry(_geometries(g.sdf), _geometries(seed_world))
    # Every visual too: the ground tiles, the walls' faces and the calibration grid's lines.
    visuals = _geometries(g.sdf, Role.kIllustration)
    _assert_same_geometry(visuals, _geometries(seed_world, Role.kIllustration))
    assert sum(link == "calibration_grid" for link, _ in visuals) == 14


def test_default_junction_data_are_seed_003_scenario_s():
    from lbdrake.scenario import AgentConfig, EgoConfig, load_scenario
    from lbdrake.sensors.infrastructure_camera import PoleCameraConfig

    g = generate(JunctionConfig())
    # The production scenario file's hidden approach, and the scenario's default paths.
    production = load_scenario(DIAGRAMS / "blind_corner.yaml", "condition_1").occlusion_approaches
    assert [ApproachConfig(**dc.asdict(a)) for a in g.approaches] == production
    assert g.rover_path == EgoConfig().path
    assert g.agent_paths["hidden"] == AgentConfig().path
    # The pole camera on its bracket (PoleCameraConfig's defaults).
    camera = PoleCameraConfig()
    np.testing.assert_allclose(g.camera.position, camera.position, rtol=0, atol=TOL)
    np.testing.assert_allclose(g.camera.look_at, camera.look_at, rtol=0, atol=TOL)
    # The grid is the one blind_corner.sdf draws: x 0..3, y -1.5..1.5, 7 x 7 points.
    assert g.grid == CalibrationGrid((0.0, -1.5), 3.0, 7)
    assert read_calibration_grid(MODELS / "blind_corner.sdf") == g.grid
    assert read_calibration_grid(g.sdf) == g.grid
    fields = g.pole_camera_fields()
    assert fields["grid_origin"] == [0.0, -1.5] and fields["grid_size_m"] == 3.0 and fields["grid_points"] == 7
    # They are PoleCameraConfig's fields: a generated seed 003 sets its defaults.
    assert dc.replace(camera, **fields) == camera


def test_config_loads_from_yaml_typed():
    text = (
        "kind: X\nhidden_side: right\nsetback_m: 1.5\nfar_wall: false\n"
        "occluded_corners: [inside, far_outside]\napproach_arms: [hidden, opposite]\n"
        "parked_cars: [[2.0, 4.0, 90.0]]\ngrid_points: 5\n"
    )
    loaded = yaml_load_typed(schema=JunctionConfig, data=text)
    assert loaded == JunctionConfig(
        kind="X",
        hidden_side="right",
        setback_m=1.5,
        far_wall=False,
        occluded_corners=["inside", "far_outside"],
        approach_arms=["hidden", "opposite"],
        parked_cars=[[2.0, 4.0, 90.0]],
        grid_points=5,
    )
    assert yaml_load_typed(schema=JunctionConfig, data=yaml_dump_typed(loaded)) == loaded


# --------------------------------------------------------------------------------------------
# Mirroring, kinds, setback, sight line


def test_mirroring_maps_every_geometry_and_datum_y_to_minus_y():
    left = JunctionConfig(
        kind="X",
        far_wall=False,
        setback_m=1.2,
        approach_arms=["hidden", "opposite"],
        occluded_corners=["inside", "outside", "far_inside", "far_outside"],
        parked_cars=[[3.0, 5.0, 30.0]],
        grid_origin_m=[0.5, -1.0],
    )
    right = dc.replace(left, hidden_side="right")
    gl, gr = generate(left), generate(right)
    for role in (Role.kProximity, Role.kIllustration):
        a, b = _geometries(gl.sdf, role), _geometries(gr.sdf, role)
        assert sorted(a) == sorted(b)
        for key, (kind, size, X) in a.items():
            kind_r, size_r, X_r = b[key]
            assert kind_r == kind
            np.testing.assert_allclose(size_r, size, rtol=0, atol=TOL)
            np.testing.assert_allclose(X_r[:3, 3], M @ X[:3, 3], rtol=0, atol=TOL, err_msg=str(key))
            np.testing.assert_allclose(X_r[:3, :3], M @ X[:3, :3] @ M, rtol=0, atol=TOL, err_msg=str(key))

    def mirror(points):
        return [[x, -y] for x, y, *_ in points]

    assert gr.rover_path == mirror(gl.rover_path)
    assert [a.lane for a in gr.approaches] == [mirror(a.lane) for a in gl.approaches]
    assert [a.name for a in gr.approaches] == ["cross_road", "cross_road_opposite"]
    assert gr.agent_paths == {arm: mirror(p) for arm, p in gl.agent_paths.items()}
    np.testing.assert_allclose(gr.camera.position, M @ gl.camera.position, rtol=0, atol=TOL)
    np.testing.assert_allclose(gr.camera.look_at, M @ gl.camera.look_at, rtol=0, atol=TOL)
    mirrored_points = gl.grid.xy() * [1.0, -1.0]
    assert sorted(map(tuple, np.round(gr.grid.xy(), 9))) == sorted(map(tuple, np.round(mirrored_points, 9)))
    assert read_calibration_grid(gr.sdf) == gr.grid


def test_the_kinds_have_their_arms_and_walls():
    near = {
        "inside_corner_wall_along_rover_road",
        "inside_corner_wall_along_cross_road",
        "outside_wall_along_rover_road",
    }
    t = generate(JunctionConfig())
    assert _walls(t) == near | {"outside_wall_along_cross_road", "far_wall"}
    assert set(t.agent_paths) == {"hidden", "opposite"}
    # An L: the opposite arm is closed by a wall, its outside corner has no cross-road wall, and
    # the agent comes down the hidden arm and turns into the rover's road.
    l_junction = generate(JunctionConfig(kind="L"))
    assert _walls(l_junction) == near | {"closed_arm_wall", "far_wall"}
    assert set(l_junction.agent_paths) == {"hidden"}
    c = l_junction.config
    assert l_junction.agent_paths["hidden"] == [
        [1.75, 0.75],
        [1.75, c.setback_m - c.rover_road_width_m + 1.75],
        [-c.lane_length_m, c.setback_m - c.rover_road_width_m + 1.75],
    ]
    # An X with all four corners walled: eight walls, no far wall; the rover's road goes on.
    x = generate(
        JunctionConfig(
            kind="X",
            far_wall=False,
            approach_arms=["hidden", "opposite"],
            occluded_corners=["inside", "outside", "far_inside", "far_outside"],
        )
    )
    far = {
        f"far_{n}"
        for n in (
            "inside_corner_wall_along_rover_road",
            "inside_corner_wall_along_cross_road",
            "outside_wall_along_rover_road",
            "outside_wall_along_cross_road",
        )
    }
    assert _walls(x) == near | {"outside_wall_along_cross_road"} | far
    assert set(x.agent_paths) == {"hidden", "opposite"} and len(x.approaches) == 2
    assert x.rover_path[-1][0] == pytest.approx(6.0 + 15.0 - junction.PATH_END_CLEARANCE_M)
    # An open T: no walled corners, only the far wall.
    assert _walls(generate(JunctionConfig(occluded_corners=[]))) == {"far_wall"}


def _raycaster(g):
    plant, scene_graph = _parse(g.sdf)
    return SceneRaycaster(scene_graph.model_inspector(), static_body_poses(plant), role=Role.kProximity)


@pytest.mark.parametrize(
    "kind,origin,direction,expected",
    [
        ("T", (0.0, 0.0), (1.0, 0.0), 6.0),  # the far wall's face at x = cross_road_width_m
        ("L", (3.0, 0.0), (0.0, -1.0), 5.25),  # the closed arm at rover_road_width_m - setback_m
        ("X", (0.0, 0.0), (1.0, 0.0), math.inf),  # the rover's road goes on through the junction
        ("X", (-2.0, 0.0), (0.0, 1.0), 0.75),  # the inside wall's face at y = setback_m
    ],
)
def test_the_far_side_closes_or_opens_by_kind(kind, origin, direction, expected):
    cfg = JunctionConfig(kind=kind, far_wall=kind != "X", occluded_corners=["inside", "outside"])
    hits = _raycaster(generate(cfg)).cast(np.array([[*origin, 0.5]]), np.array([[*direction, 0.0]]))
    assert float(hits.t_hit[0]) == pytest.approx(expected, abs=1e-5)


@pytest.mark.parametrize("setback", [0.5, 0.75, 1.3, 2.0])
@pytest.mark.parametrize("side", ["left", "right"])
def test_setback_puts_the_inside_wall_face_at_y_setback(setback, side):
    g = generate(JunctionConfig(setback_m=setback, hidden_side=side))
    _, size, X = _geometries(g.sdf)[("inside_corner_wall_along_rover_road", "collision")]
    near_face = abs(X[1, 3]) - size[1] / 2  # the face toward the rover's path
    assert near_face == pytest.approx(setback, rel=0, abs=TOL)
    assert np.sign(X[1, 3]) == (1.0 if side == "left" else -1.0)
    # The cross road's wall keeps its face on the blind-corner line x = 0.
    _, size_c, X_c = _geometries(g.sdf)[("inside_corner_wall_along_cross_road", "collision")]
    assert X_c[0, 3] + size_c[0] / 2 == pytest.approx(0.0, rel=0, abs=TOL)


@pytest.mark.parametrize(
    "setback,side,sensor_x", [(0.75, "left", -1.0), (0.75, "right", -2.5), (1.5, "left", -0.6), (2.0, "right", -1.8)]
)
def test_sight_line_past_the_corner_matches_a_ray_cast(setback, side, sensor_x):
    cfg = JunctionConfig(setback_m=setback, hidden_side=side)
    lane_x = cfg.lane_offset_m
    reach = sight_line_reach_m(cfg, (sensor_x, 0.0), lane_x)
    # The line from the sensor through the corner's vertex (0, setback), analytically.
    assert reach == pytest.approx(setback * (lane_x - sensor_x) / -sensor_x)
    sign = 1.0 if side == "left" else -1.0
    ys = reach + np.arange(-0.1, 0.1, 0.001)
    targets = np.stack([np.full_like(ys, lane_x), sign * ys, np.full_like(ys, 0.5)], axis=1)
    origin = np.array([sensor_x, 0.0, 0.5])
    d = targets - origin
    dist = np.linalg.norm(d, axis=1)
    hits = _raycaster(generate(cfg)).cast(origin[None, :], d / dist[:, None])
    seen = hits.t_hit >= dist - 1e-4
    # Seen up to the sight line, hidden beyond it (to the 1 mm of the sweep).
    assert seen[ys < reach - 0.001].all() and not seen[ys > reach + 0.001].any()


def test_sight_line_is_open_without_an_inside_wall_or_past_the_corner():
    assert sight_line_reach_m(JunctionConfig(occluded_corners=["outside"]), (-1.0, 0.0), 1.75) == math.inf
    assert sight_line_reach_m(JunctionConfig(), (0.2, 0.0), 1.75) == math.inf


@pytest.mark.parametrize(
    "cfg",
    [
        JunctionConfig(),
        JunctionConfig(setback_m=2.0),
        JunctionConfig(hidden_side="right"),
        JunctionConfig(kind="X", far_wall=False, rover_road_width_m=8.0),
        JunctionConfig(kind="L", cross_road_width_m=4.0),
    ],
    ids=["seed003", "setback2", "right", "x_wide", "l_narrow"],
)
def test_pole_camera_sees_the_grid_it_is_calibrated_on(cfg):
    from lbdrake.sensors.infrastructure_camera import PoleCameraConfig

    g = generate(cfg)
    cam = PoleCameraConfig()
    fx = cam.width / 2 / math.tan(math.radians(cam.hfov_deg) / 2)
    X_WC = RigidTransform(camera_rotation(g.camera.position, g.camera.look_at), np.asarray(g.camera.position))
    pts = np.column_stack([g.grid.xy(), np.zeros(len(g.grid.xy()))])
    depth = (pts - X_WC.translation()) @ X_WC.rotation().matrix()[:, 2]
    uv = project(pts, X_WC, fx, fx, cam.width / 2, cam.height / 2)
    assert (depth > 0).all()
    assert ((uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)).all()
    # The pole stands at its offset from the junction's outer corner, at the camera's height.
    _, size, X = _geometries(g.sdf)[("camera_pole", "collision")]
    sign = 1.0 if cfg.hidden_side == "left" else -1.0
    outer = np.array([cfg.cross_road_width_m, sign * (cfg.setback_m - cfg.rover_road_width_m)])
    np.testing.assert_allclose(
        X[:2, 3], outer + [cfg.camera_pole_offset_m[0], sign * cfg.camera_pole_offset_m[1]], rtol=0, atol=TOL
    )
    assert size[1] == cfg.camera_height_m == g.camera.position[2]


def test_parked_cars_are_parked_car_sdf_at_their_poses():
    pose = [0.95, 3.3, 90.0]
    g = generate(JunctionConfig(parked_cars=[pose]))
    ours = {geom: v for (link, geom), v in _geometries(g.sdf).items() if link == "parked_car_0"}
    theirs = {geom: v for (_, geom), v in _geometries(MODELS / "parked_car.sdf").items()}
    assert sorted(ours) == sorted(theirs)
    c, s = math.cos(math.radians(pose[2])), math.sin(math.radians(pose[2]))
    X_WB = np.array([[c, -s, 0, pose[0]], [s, c, 0, pose[1]], [0, 0, 1, 0], [0, 0, 0, 1]])
    for name, (kind, size, X_BG) in theirs.items():
        assert ours[name][0] == kind
        np.testing.assert_allclose(ours[name][1], size, rtol=0, atol=TOL)
        np.testing.assert_allclose(ours[name][2], X_WB @ X_BG, rtol=0, atol=TOL)


# --------------------------------------------------------------------------------------------
# The cache


def test_world_file_is_cached_by_content(tmp_path, monkeypatch):
    monkeypatch.setenv("LBDRAKE_CACHE", str(tmp_path))
    cfg = JunctionConfig()
    path = world_file(cfg)
    assert path.parent == tmp_path / "worlds" and path.suffix == ".sdf"
    assert path.read_text() == generate(cfg).sdf
    os.utime(path, ns=(1_600_000_000_000_000_000, 1_600_000_000_000_000_000))
    # Another object with the same content (6 and 6.0 alike), and the same config from YAML:
    # the same file, not written again.
    same = [
        JunctionConfig(),
        JunctionConfig(rover_road_width_m=6, cross_road_width_m=6),
        yaml_load_typed(schema=JunctionConfig, data=yaml_dump_typed(cfg)),
    ]
    for other in same:
        assert world_file(other) == path
    assert path.stat().st_mtime_ns == 1_600_000_000_000_000_000
    # A changed world, or another generator version: another file (named by the text's hash).
    moved = world_file(dc.replace(cfg, setback_m=1.0))
    assert moved != path and moved.read_text() == generate(dc.replace(cfg, setback_m=1.0)).sdf
    # Which arms have agents changes the scenario's paths, not the world: the same file.
    assert world_file(dc.replace(cfg, approach_arms=["hidden", "opposite"])) == path
    monkeypatch.setattr(junction, "GENERATOR_VERSION", "junction-test")
    assert world_file(cfg) not in (path, moved)
    # Written atomically: nothing but finished .sdf files is left behind.
    assert all(p.suffix == ".sdf" for p in (tmp_path / "worlds").iterdir())


def test_a_tampered_cached_world_is_rewritten_and_said(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LBDRAKE_CACHE", str(tmp_path))
    cfg = JunctionConfig()
    path = world_file(cfg)
    text = path.read_text()
    path.write_text(text.replace("<size>", "<size>1", 1))  # an edited wall size
    assert world_file(cfg) == path and path.read_text() == text
    assert "rewriting it" in capsys.readouterr().err
    path.write_text(text[: len(text) // 2])  # truncated
    assert world_file(cfg) == path and path.read_text() == text
    world_file(cfg)
    assert capsys.readouterr().err.count("rewriting") == 1  # once per damage, then silent


def test_cached_world_parses_from_its_path(tmp_path, monkeypatch):
    monkeypatch.setenv("LBDRAKE_CACHE", str(tmp_path))
    cfg = JunctionConfig(kind="L", hidden_side="right")
    _assert_same_geometry(_geometries(world_file(cfg)), _geometries(generate(cfg).sdf))


# --------------------------------------------------------------------------------------------
# Bad configs


BAD = [
    ({"kind": "Y"}, "kind"),
    ({"hidden_side": "up"}, "hidden_side"),
    ({"rover_road_width_m": -6.0}, "rover_road_width_m"),
    ({"cross_road_width_m": 0.0}, "cross_road_width_m"),
    ({"wall_height_m": 0.0}, "wall_height_m"),
    ({"wall_thickness_m": float("nan")}, "wall_thickness_m"),
    ({"setback_m": 0.0}, "setback_m"),
    ({"setback_m": -0.5}, "setback_m"),
    ({"setback_m": 6.0}, "setback_m"),  # on the outside edge
    ({"setback_m": 7.5}, "setback_m"),  # beyond the road
    ({"lane_offset_m": 6.5}, "lane_offset_m"),
    ({"occluded_corners": ["far_inside"]}, "occluded_corners"),  # a T has no far corners
    ({"occluded_corners": ["inside", "inside"]}, "occluded_corners"),
    ({"occluded_corners": ["behind"]}, "occluded_corners"),
    ({"kind": "L", "approach_arms": ["opposite"]}, "approach_arms"),
    ({"approach_arms": ["sideways"]}, "approach_arms"),
    ({"kind": "X"}, "far_wall"),  # an X has no far side
    ({"arm_length_m": 5.0}, "arm_length_m"),  # inside the junction (5.25 m)
    ({"lane_length_m": 20.0}, "lane_length_m"),  # beyond the arms (15.1 m)
    ({"lane_length_m": 3.0}, "lane_length_m"),  # does not leave the junction
    ({"kind": "L", "approach_length_m": 10.0}, "lane_length_m"),
    ({"far_wall_half_length_m": 4.0}, "far_wall_half_length_m"),  # open beside the junction
    ({"grid_origin_m": [4.0, -1.5]}, "grid_origin_m"),  # x 4..7, the road ends at 6
    ({"grid_origin_m": [0.0]}, "grid_origin_m"),
    ({"grid_points": 2}, "grid_points"),
    ({"grid_size_m": -3.0}, "grid_size_m"),
    ({"parked_cars": [[1.0, 2.0]]}, "parked_cars[0]"),
    ({"camera_bracket_m": [0.1]}, "camera_bracket_m"),
    ({"camera_height_m": 0.0}, "camera_height_m"),
    ({"approach_height_m": -0.15}, "approach_height_m"),
]


@pytest.mark.parametrize("overrides,field", BAD, ids=[f"{f}-{i}" for i, (_, f) in enumerate(BAD)])
def test_a_junction_that_does_not_close_names_its_field(overrides, field):
    cfg = JunctionConfig(**overrides)
    with pytest.raises(ScenarioError) as e:
        cfg.validate("scenario.junction")
    message = str(e.value)
    assert f"'scenario.junction.{field}'" in message and "\n" not in message
    # Nothing is generated or cached from it.
    with pytest.raises(ScenarioError):
        generate(cfg)


def test_every_good_corner_of_the_family_validates():
    for kind in junction.KINDS:
        for side in junction.SIDES:
            for setback in (0.5, 2.0):
                cfg = JunctionConfig(
                    kind=kind,
                    hidden_side=side,
                    setback_m=setback,
                    far_wall=kind != "X",
                    occluded_corners=list(junction.CORNERS[kind]),
                    approach_arms=list(junction.ARMS[kind]),
                )
                cfg.validate()
                assert len(_geometries(generate(cfg).sdf)) > 0
