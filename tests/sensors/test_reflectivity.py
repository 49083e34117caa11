"""Lidar reflectivity per geometry from the scenario's ``surface_reflectivity``: the patterns a user
writes (scenario file or --set) win over the defaults, and a return's intensity follows
rho cos(theta) / R^2 (sensors/lidar.py)."""

import fnmatch

import numpy as np
import pytest
from lidar_scenes import MovingFrame, first_scan
from pydrake.geometry import GeometryFrame
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from conftest import SCENARIOS
from lbdrake.geometry.scene_raycaster import SceneRaycaster
from lbdrake.paths import add_lbdrake_package, resolve_model_uri
from lbdrake.scenario import Scenario, load_scenario
from lbdrake.sensors.lidar import Lidar, LidarConfig, reflectivity_table

DEFAULTS = Scenario().surface_reflectivity  # {"*rc_car*": 0.8, "*far_wall*": 0.6, ...}
USER_RHO = 0.2
# The RC car (models/rc_car.sdf): a 0.45 x 0.2 x 0.13 m box, centred 0.085 m above its body
# origin. Welded with its body at CAR_X on the x axis, its rear face is the plane x = REAR_X.
CAR_X = 3.0
REAR_X = CAR_X - 0.45 / 2
SENSOR_Z = 0.085


def scenario_with(tmp_path, how: str, patterns: str) -> Scenario:
    """The blind-corner test scenario with ``surface_reflectivity: patterns`` set from a scenario
    file (how="file") or a --set override (how="set")."""
    if how == "file":
        f = tmp_path / "mine.yaml"
        f.write_text(f"mine:\n  surface_reflectivity: {patterns}\n")
        return load_scenario(f, "mine")
    return load_scenario(SCENARIOS / "blind_corner.yaml", "condition_1", [f"surface_reflectivity: {patterns}"])


def add_models(builder, *uris_and_poses):
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    static_poses = {}
    for uri, X_WB in uris_and_poses:
        (instance,) = parser.AddModels(str(resolve_model_uri(uri)))
        if X_WB is not None:
            body = plant.GetBodyByName("body", instance)
            plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WB)
            static_poses[body] = X_WB
    plant.Finalize()
    return plant, scene_graph, {plant.GetBodyFrameIdOrThrow(b.index()): X for b, X in static_poses.items()}


def matches(g, pattern: str) -> bool:
    return fnmatch.fnmatch(g.name, pattern) or fnmatch.fnmatch(g.frame_name, pattern)


@pytest.mark.parametrize("how", ["file", "set"])
@pytest.mark.parametrize("pattern", ["*rc_car*", "rc_car::*"])
def test_user_pattern_sets_the_reflectivity_of_the_real_rc_car(tmp_path, how, pattern):
    """'*rc_car*' replaces a default's value; 'rc_car::*' is a new pattern that matches the same
    geometry as the default '*rc_car*' (0.8) and must still win."""
    s = scenario_with(tmp_path, how, f'{{"{pattern}": {USER_RHO}}}')
    plant, scene_graph, _ = add_models(
        DiagramBuilder(),
        ("package://lbdrake/blind_corner.sdf", None),
        ("package://lbdrake/rc_car.sdf", RigidTransform([CAR_X, 0.0, 0.0])),
    )
    geometries = SceneRaycaster(scene_graph.model_inspector(), static_poses={}).geometries
    rho = reflectivity_table(geometries, s.surface_reflectivity, s.default_reflectivity)

    by_frame = {
        "rc_car::body": USER_RHO,
        "blind_corner::far_wall": DEFAULTS["*far_wall*"],
        "blind_corner::camera_pole": DEFAULTS["*camera_pole*"],
    }
    for frame, expected in by_frame.items():
        k = [i for i, g in enumerate(geometries) if g.frame_name == frame]
        assert k, f"no geometry on {frame}"
        assert rho[k] == pytest.approx(expected)
    others = [i for i, g in enumerate(geometries) if not any(matches(g, p) for p in s.surface_reflectivity)]
    assert others and np.all(rho[others] == s.default_reflectivity)
    # What the loader's ordering fixes: appended after the defaults, the new pattern never won.
    if pattern not in DEFAULTS:
        appended = reflectivity_table(geometries, {**DEFAULTS, pattern: USER_RHO}, 0.5)
        rc = [i for i, g in enumerate(geometries) if g.frame_name == "rc_car::body"]
        assert appended[rc] == pytest.approx(DEFAULTS["*rc_car*"])


def rear_face_scan(s: Scenario):
    """One VLP-16 revolution (noiseless ranges) from the origin, 0.085 m up, at the RC car welded
    at x = CAR_X; the lidar takes its reflectivity from scenario ``s``."""
    builder = DiagramBuilder()
    plant, scene_graph, static_poses = add_models(
        builder, ("package://lbdrake/rc_car.sdf", RigidTransform([CAR_X, 0.0, 0.0]))
    )
    src = scene_graph.RegisterSource("rig")
    sensor = scene_graph.RegisterFrame(src, GeometryFrame("sensor_body"))
    mover = builder.AddSystem(MovingFrame(src, sensor, (0.0, 0.0, SENSOR_Z), (0.0, 0.0, 0.0)))
    builder.Connect(mover.get_output_port(), scene_graph.get_source_pose_port(src))
    raycaster = SceneRaycaster(scene_graph.model_inspector(), static_poses, exclude_frames=[sensor])
    lidar = builder.AddSystem(
        Lidar(
            LidarConfig(range_noise=False),
            raycaster,
            sensor,
            seed=s.seed,
            reflectivity=s.surface_reflectivity,
            default_reflectivity=s.default_reflectivity,
        )
    )
    builder.Connect(scene_graph.get_query_output_port(), lidar.GetInputPort("query"))
    return first_scan(Simulator(builder.Build()), lidar)


def test_return_intensity_from_the_rc_car_scales_as_the_users_rho(tmp_path):
    user = rear_face_scan(scenario_with(tmp_path, "file", f'{{"rc_car::*": {USER_RHO}}}'))
    default = rear_face_scan(Scenario())
    # From straight behind only the rear face is visible (the sensor is below the roof): every
    # return lies on the plane x = REAR_X, whose normal is -x, so cos(theta) = x / R.
    assert len(user.xyz) >= 20
    np.testing.assert_allclose(user.xyz[:, 0], REAR_X, atol=1e-4)
    R = np.linalg.norm(user.xyz.astype(float), axis=1)
    np.testing.assert_allclose(user.intensity, USER_RHO * (user.xyz[:, 0] / R) / R**2, rtol=1e-5)
    # Same rays, same geometry: intensities differ by the ratio of the reflectivities only.
    assert np.array_equal(user.ring, default.ring) and np.array_equal(user.time, default.time)
    np.testing.assert_allclose(user.intensity / default.intensity, USER_RHO / DEFAULTS["*rc_car*"], rtol=1e-5)
