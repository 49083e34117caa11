"""The Lidar block: analytic ranges, a moving body at each slice's time, beam tables, noise and
seeds, return probability, field of view, seed 003's low RC car under the lowest beam, bad
configurations."""

import math

import numpy as np
import pytest
from lidar_scenes import first_scan, lidar_rig, moving_target_rig, room
from pydrake.geometry import Box, Cylinder
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.errors import ScenarioError
from lbdrake.scenario import load_scenario
from lbdrake.sensors.lidar import LidarConfig, MountConfig
from lbdrake.sensors.lidar_presets import PRESETS

# Seed 003's RC car (models/rc_car.sdf: chassis top 0.085 + 0.13 / 2) and its foam block
# (models/rc_car_foam_block.sdf: top 0.25 + 0.2 / 2).
RC_CAR_TOP_M, FOAM_TOP_M = 0.15, 0.35


def _cfg(**kw):
    kw.setdefault("mount", MountConfig(xyz=[0, 0, 0], rpy_deg=[0, 0, 0]))
    return LidarConfig(**kw)


def test_noiseless_ranges_to_plane_box_and_cylinder_are_analytic():
    shapes = [
        ("plane_ahead", Box(0.2, 40.0, 40.0), RigidTransform([6.1, 0, 0])),  # face x = 6
        ("box_left", Box(1.0, 1.0, 1.0), RigidTransform([0.0, 3.5, 0.0])),  # face y = 3
        ("cylinder_behind", Cylinder(0.5, 4.0), RigidTransform([-4.0, 0.0, 0.0])),
    ]
    sim, lidar, _ = lidar_rig(_cfg(range_noise=False), shapes)
    scan = first_scan(sim, lidar)
    d = scan.xyz.astype(float) / np.linalg.norm(scan.xyz, axis=1, keepdims=True)
    r = scan.range.astype(float)
    ahead = d[:, 0] > 0.99 * np.linalg.norm(d[:, :2], axis=1)
    np.testing.assert_allclose(r[ahead], 6.0 / d[ahead, 0], atol=1e-3)
    left = (np.abs(scan.xyz[:, 0]) < 0.45) & (scan.xyz[:, 1] > 2.5) & (np.abs(scan.xyz[:, 2]) < 0.45)
    assert left.sum() > 10
    np.testing.assert_allclose(r[left], 3.0 / d[left, 1], atol=1e-3)
    behind = (scan.xyz[:, 0] < -2.0) & (np.abs(scan.xyz[:, 1]) < 0.3)
    assert behind.sum() > 10
    # Ray o + t d against the circle (x + 4)^2 + y^2 = 0.25 in the plane.
    a = d[behind, 0] ** 2 + d[behind, 1] ** 2
    b = 2 * 4.0 * d[behind, 0]
    c = 16.0 - 0.25
    t = (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)
    np.testing.assert_allclose(r[behind], t, atol=1e-3)


def test_a_moving_body_is_cast_at_its_pose_at_each_slices_time():
    # A wall (face x = 6 at t = 0) coming at a resting lidar at 10 m/s: 1 m in a revolution. A
    # point of slice k lies on the face where it was at slice k's time, x = 6 - 10 t_k.
    v = -10.0
    wall = [("wall", Box(0.2, 40.0, 40.0), RigidTransform([0.1, 0, 0]))]
    sim, lidar, _ = moving_target_rig(_cfg(range_noise=False), wall, p0=(6.0, 0.0, 0.0), v=(v, 0.0, 0.0))
    scan = first_scan(sim, lidar)
    p_W = scan.points_world()
    d = p_W / np.linalg.norm(p_W, axis=1, keepdims=True)
    on_wall = d[:, 0] > 0.5
    slices = len(scan.slice_times)
    k = scan.slice_of_points()[on_wall]
    assert len(np.unique(k)) > slices / 4  # the wall spans many slices ...
    t_k = scan.slice_times[k]
    assert np.ptp(t_k) * abs(v) > 0.3  # ... far apart in time
    np.testing.assert_allclose(p_W[on_wall, 0], 6.0 + v * t_k, atol=1e-3)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_preset_rings_and_point_count_match_the_table(preset):
    spec = PRESETS[preset]
    sim, lidar, _ = lidar_rig(
        _cfg(preset=preset, range_noise=False, slices_per_revolution=10), room(half=8.0, height=5.0)
    )  # close enough that no return is weak
    scan = first_scan(sim, lidar)
    cols = int(round((360.0 if spec.spinning else spec.horizontal_fov_deg) / spec.azimuth_step_deg))
    cols += 0 if spec.spinning else 1
    assert len(scan) == cols * spec.channels  # every ray returns in a closed room
    el = np.degrees(np.arcsin(scan.xyz[:, 2] / np.linalg.norm(scan.xyz, axis=1)))
    table = np.sort(spec.elevations_deg)
    for ring in range(spec.channels):
        np.testing.assert_allclose(el[scan.ring == ring], table[ring], atol=1e-3)
    assert scan.time.min() >= 0 and scan.time.max() < 1.0 / spec.rotation_rate_hz


def test_seed_tables():
    assert PRESETS["VLP-16"].elevations_deg[:4] == (-15.0, 1.0, -13.0, 3.0)  # laser order
    assert sorted(PRESETS["VLP-16"].elevations_deg) == [float(e) for e in range(-15, 16, 2)]
    assert len(PRESETS["VLP-16"].elevations_deg) * PRESETS["VLP-16"].columns == 28_800
    p40, p20 = PRESETS["Pandar40"], PRESETS["Pandar20B"]
    assert (p40.channels, min(p40.elevations_deg), max(p40.elevations_deg)) == (40, -16.0, 7.0)
    assert (p20.channels, min(p20.elevations_deg), max(p20.elevations_deg)) == (20, -19.0, 3.0)
    steps40 = np.diff(np.sort(p40.elevations_deg))
    assert steps40.min() == pytest.approx(1 / 3, abs=0.01) and steps40.max() == pytest.approx(1.0)
    steps20 = np.diff(np.sort(p20.elevations_deg))
    assert steps20.min() == pytest.approx(0.33, abs=0.01) and steps20.max() == pytest.approx(5.0)
    hap = PRESETS["Livox-HAP"]
    assert hap.horizontal_fov_deg == 120 and (max(hap.elevations_deg) - min(hap.elevations_deg)) == pytest.approx(25)
    assert hap.azimuth_step_deg == 0.18 and np.diff(hap.elevations_deg).mean() == pytest.approx(0.23, abs=0.005)


@pytest.mark.parametrize("preset", ["VLP-16", "Pandar40"])
def test_range_noise_matches_the_preset_accuracy(preset):
    sim, lidar, _ = lidar_rig(_cfg(preset=preset), room())
    scan = first_scan(sim, lidar)
    err = scan.range.astype(float) - scan.truth_range.astype(float)
    assert np.std(err) == pytest.approx(PRESETS[preset].range_sigma_m, rel=0.10)
    assert abs(np.mean(err)) < 3 * PRESETS[preset].range_sigma_m / math.sqrt(len(err)) + 1e-4


def test_same_seed_same_scan_and_other_seed_differs():
    # A room where every ray returns strongly (no random drop-outs): only the range noise is random.
    scene = room(half=8.0, height=5.0)
    sim, lidar, _ = lidar_rig(_cfg(), scene, seed=7)
    a = first_scan(sim, lidar)
    b = first_scan(*lidar_rig(_cfg(), scene, seed=7)[:2])
    c = first_scan(*lidar_rig(_cfg(), scene, seed=8)[:2])
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.range, b.range)
    assert not np.array_equal(a.xyz, c.xyz)
    # The other seed hits the same surfaces along the same rays ...
    assert len(a) == len(c) == lidar.rays_per_revolution
    np.testing.assert_array_equal(a.truth_range, c.truth_range)
    np.testing.assert_array_equal(a.ring, c.ring)
    # ... with an independent noise draw: the difference of two N(0, sigma) draws has std
    # sqrt(2) sigma, and the two draws are uncorrelated (|r| within 4 / sqrt(N)).
    sigma = PRESETS["VLP-16"].range_sigma_m
    e_a = a.range.astype(float) - a.truth_range
    e_c = c.range.astype(float) - c.truth_range
    assert np.std(e_a - e_c) == pytest.approx(math.sqrt(2) * sigma, rel=0.05)
    assert abs(np.corrcoef(e_a, e_c)[0, 1]) < 4 / math.sqrt(len(a))


def test_open_sky_min_range_and_intensity_falloff():
    # Only a wall ahead at 5 m and a post inside the blind zone: everything else is sky.
    shapes = [
        ("wall", Box(0.2, 4.0, 4.0), RigidTransform([5.1, 0, 0])),
        ("post", Box(0.05, 0.05, 4.0), RigidTransform([0.0, 0.3, 0.0])),
    ]
    sim, lidar, _ = lidar_rig(_cfg(range_noise=False), shapes)
    scan = first_scan(sim, lidar)
    assert len(scan) > 0 and scan.range.min() >= lidar.spec.min_range_m
    assert np.all(scan.xyz[:, 0] > 4.9)  # no sky, no blind-zone post
    # P = rho cos(theta) / R^2 with the default reflectivity 0.5 on a plane x = 5.
    cos_theta = 5.0 / scan.range
    np.testing.assert_allclose(scan.intensity, 0.5 * cos_theta / scan.range**2, rtol=1e-4)


@pytest.mark.parametrize("scale,expected", [(1.0, 0.5), (0.25, 0.0), (4.0, 1.0)])
def test_return_probability_falls_with_power(scale, expected):
    # A 10 % reflector at the VLP-16's 100 m max range sits at the 50 % point; a quarter of that
    # power almost never returns, four times it almost always does.
    R = 95.0
    shapes = [("far_wall", Box(0.2, 400.0, 400.0), RigidTransform([R + 0.1, 0, 0]))]
    sim, lidar, _ = lidar_rig(_cfg(range_noise=False, horizontal_fov_deg=10.0, detection_softness=0.2), shapes)
    rho = scale * 0.1 * (R / 100.0) ** 2
    lidar._rho[:] = rho
    lidar._rho32[:] = rho
    scan = first_scan(sim, lidar)
    # Rays within 2 deg of the wall normal: P = rho cos / R^2 within 0.1 % of nominal.
    d = lidar.pattern.directions_S
    on_axis = d[:, 0] > math.cos(math.radians(2.0))
    seen = np.linalg.norm(scan.xyz[:, 1:], axis=1) < R * math.tan(math.radians(2.0))
    frac = seen.sum() / on_axis.sum()
    assert frac == pytest.approx(expected, abs=0.08)


def _measure_in_numpy(lidar, hits, d_S, d_W, ring, t, rng):
    """The measurement model written out in numpy, as the module docstring states it."""
    spec, cfg = lidar.spec, lidar._config
    r = hits.t_hit
    ok = (r >= spec.min_range_m) & (r <= spec.max_range_m)
    nrm = hits.normal_W
    cos_inc = np.abs(nrm[:, 0] * d_W[:, 0] + nrm[:, 1] * d_W[:, 1] + nrm[:, 2] * d_W[:, 2])
    with np.errstate(invalid="ignore"):
        power = lidar._rho32[hits.geometry] * cos_inc / (r * r)
    keep = ok & (power > lidar._p_sure)
    weak = np.flatnonzero(ok & ~keep)
    z = (np.log(np.maximum(power[weak], 1e-30)) - lidar._log_p50) / cfg.detection_softness
    u = rng.random(len(weak), dtype=np.float32)
    keep[weak] = u < 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))
    idx = np.flatnonzero(keep)
    truth = r[idx]
    noise = rng.standard_normal(len(idx), dtype=np.float32) * np.float32(spec.range_sigma_m)
    r_meas = truth + noise if cfg.range_noise else truth
    return d_S[idx] * r_meas[:, None], power[idx], ring[idx], t[idx], r_meas, truth


@pytest.mark.parametrize("range_noise", [True, False])
def test_the_compiled_measurement_model_is_its_numpy_form_bit_for_bit(range_noise):
    # Hits of every kind: misses, inside the minimum range, beyond the maximum, strong returns
    # and weak ones around the 50 % point (which draw), on two reflectivities and any incidence.
    from lbdrake.geometry.scene_raycaster import RayHits

    _, lidar, _ = lidar_rig(_cfg(range_noise=range_noise), room())
    p = lidar.pattern
    n = len(p.time)
    rng = np.random.default_rng(11)
    r = rng.choice([0.2, 3.0, 20.0, 90.0, 99.0, 120.0], n).astype(np.float32) * rng.uniform(0.9, 1.1, n).astype(
        np.float32
    )
    r[rng.random(n) < 0.1] = np.inf
    geometry = np.where(np.isfinite(r), rng.integers(0, len(lidar._rho) - 1, n), -1)
    lidar._rho32[:-1] = rng.uniform(0.02, 0.9, len(lidar._rho) - 1)
    normal = rng.normal(size=(n, 3)).astype(np.float32)
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    normal[~np.isfinite(r)] = 0.0
    hits = RayHits(t_hit=r, geometry=geometry, normal_W=normal)
    d_W = rng.normal(size=(n, 6)).astype(np.float32)[:, 3:]  # a strided view, as the scan passes
    d_W /= np.linalg.norm(d_W, axis=1)[:, None]
    args = (hits, p.directions_S, d_W, p.ring, p.time)
    ours = lidar._measure(*args, np.random.default_rng(5))
    ref = _measure_in_numpy(lidar, *args, np.random.default_rng(5))
    for a, b in zip(ours, ref):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    weak = (ref[1] < lidar._p_sure).sum()
    assert weak > 100 and len(ref[0]) < np.isfinite(r).sum()  # some weak kept, some dropped


def test_horizontal_fov_sector():
    sim, lidar, _ = lidar_rig(_cfg(horizontal_fov_deg=180.0, range_noise=False), room(half=8.0, height=5.0))
    scan = first_scan(sim, lidar)
    assert len(scan) == 16 * 900
    # The forward half only (a column's lasers fire over 35 us, turning it by < 0.2 deg).
    az = np.degrees(np.arctan2(scan.xyz[:, 1], scan.xyz[:, 0]))
    assert np.all(np.abs(az) <= 90.2)


def _points_on_rc_car(foam: bool, gap_m: float):
    """Lidar returns on the RC car parked across the rover's path, its near side gap_m ahead of
    the lidar (horizontally); returns (points, geometric limit)."""
    s = load_scenario(
        SCENARIOS / "blind_corner.yaml",
        "condition_1",
        ["ego.cruise_speed_mps: 0.0", "agents[0].speed_mps: 0.0", f"agents[0].foam_block: {str(foam).lower()}"],
    )
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.ego.joint.set_pose(pc, [-3.0, 0.0], 0.0)
    x_lidar = -3.0 + s.ego.lidars[0].mount.xyz[0]
    built.agents[0].joint.set_pose(pc, [x_lidar + gap_m + 0.1, 0.0], -math.pi / 2)  # 0.2 m wide
    sim.AdvanceTo(0.11)
    lidar = built.lidars[0]
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    p = scan.points_world()
    on = (np.abs(p[:, 0] - (x_lidar + gap_m + 0.1)) < 0.15) & (np.abs(p[:, 1]) < 0.3) & (p[:, 2] > 0.01)
    top = FOAM_TOP_M if foam else RC_CAR_TOP_M
    lowest = -math.radians(min(lidar.spec.elevations_deg))
    limit = (s.ego.lidars[0].mount.xyz[2] - top) / math.tan(lowest)
    return p[on], limit


def test_low_rc_car_vanishes_under_the_lowest_beam_closer_than_the_geometric_limit():
    # Seed 003 §2.1.2: from the 0.586 m mount the -15 deg beam reaches the 0.15 m roof at ~1.63 m.
    pts_far, limit = _points_on_rc_car(foam=False, gap_m=2.5)
    assert limit == pytest.approx((0.586 - 0.15) / math.tan(math.radians(15.0)), abs=1e-6)
    assert len(pts_far) > 10
    pts_near, _ = _points_on_rc_car(foam=False, gap_m=limit - 0.25)  # far side inside the limit
    assert len(pts_near) == 0
    # With the foam block (top 0.35 m) the same spot is seen.
    pts_foam, limit_foam = _points_on_rc_car(foam=True, gap_m=limit - 0.25)
    assert limit_foam < limit - 0.25 and len(pts_foam) > 10


@pytest.mark.parametrize(
    "override,field",
    [
        ("ego.lidars[0].preset: VLP-99", "ego.lidars[0].preset"),
        ("ego.lidars[0]: {preset: custom}", "ego.lidars[0].beam_elevations_deg"),
        ("ego.lidars[0].horizontal_fov_deg: -90", "ego.lidars[0].horizontal_fov_deg"),
        ("ego.lidars[0].rotation_rate_hz: -10", "ego.lidars[0].rotation_rate_hz"),
        ("ego.lidars[0].mount: {xyz: [0, 0]}", "ego.lidars[0].mount"),
        ("ego.lidars[0].slices_per_revolution: 0", "ego.lidars[0].slices_per_revolution"),
    ],
)
def test_bad_lidar_config_names_the_field(override, field):
    with pytest.raises(ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(SCENARIOS / "blind_corner.yaml", "condition_1", [override])
