"""The GNSS receiver (lbdrake/sensors/gnss.py) through its ports: rate, zones, noise, seeds."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.errors import ScenarioError
from lbdrake.scenario import load_scenario
from lbdrake.sensors.gnss import Gnss, GnssConfig, GnssZone

GARAGE = SCENARIOS / "parking_garage.yaml"

SIGMA_H, SIGMA_V = 0.3, 0.5
OUTAGE = GnssZone(name="car_park", box=[0.0, -12.0, 40.0, 12.0], mode="outage")
MULTIPATH = GnssZone(
    name="street", box=[-25.0, -8.0, -5.0, 8.0], mode="multipath", bias_m=[0.8, -0.5, 0.3], sigma_scale=3.0
)
OPEN_SKY = np.array([-40.0, 3.0, 0.2])  # outside both zones
IN_CAR_PARK = np.array([10.0, -2.0, 0.2])
IN_STREET = np.array([-15.0, 1.0, 0.2])


def _receiver(p_W, seed: int = 7, rate_hz: float = 5.0):
    cfg = GnssConfig(
        enabled=True, rate_hz=rate_hz, sigma_horizontal_m=SIGMA_H, sigma_vertical_m=SIGMA_V, zones=[OUTAGE, MULTIPATH]
    )
    gnss = Gnss(cfg, body_index=0, seed=seed)
    ctx = gnss.CreateDefaultContext()
    gnss.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make([RigidTransform(p_W)]))
    return gnss, ctx


def _fixes(p_W, n: int, seed: int = 7) -> np.ndarray:
    """n successive fixes of a receiver held at p_W (forced updates: each a new fix)."""
    gnss, ctx = _receiver(p_W, seed)
    port = gnss.GetOutputPort("fix")
    out = np.empty((n, 7))
    for k in range(n):
        gnss.ExecuteForcedEvents(ctx)
        out[k] = port.Eval(ctx)
    return out


def _assert_noise(fixes, p_W, bias, sigma):
    """Mean within 4 standard errors (sigma / sqrt(n)) of p + bias; the sample SD within 4 of
    its standard errors (sigma / sqrt(2 (n - 1))) of sigma, per axis."""
    n = len(fixes)
    err = fixes[:, :3] - p_W - bias
    np.testing.assert_array_less(np.abs(err.mean(axis=0)), 4 * sigma / math.sqrt(n))
    np.testing.assert_array_less(np.abs(err.std(axis=0, ddof=1) - sigma), 4 * sigma / math.sqrt(2 * (n - 1)))


def test_fixes_come_at_the_configured_rate_stamped_with_their_time():
    rate = 5.0
    gnss, _ = _receiver(OPEN_SKY, rate_hz=rate)
    sim = Simulator(gnss)
    ctx = sim.get_mutable_context()
    gnss.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make([RigidTransform(OPEN_SKY)]))
    assert gnss.GetOutputPort("fix").Eval(ctx)[6] == -1.0  # no fix before the first
    stamps, positions = [], []

    def record(root_context):
        fix = gnss.GetOutputPort("fix").Eval(root_context)
        if fix[6] >= 0 and (not stamps or fix[6] != stamps[-1]):
            stamps.append(fix[6])
            positions.append(fix[:3].copy())

    sim.set_monitor(record)
    sim.AdvanceTo(2.0 + 0.5 / rate)
    np.testing.assert_allclose(stamps, np.arange(11) / rate, atol=1e-12)  # 0, 0.2, ..., 2.0 s
    assert len({tuple(p) for p in positions}) == len(positions)  # a fresh draw each


def test_outage_zone_gives_an_invalid_fix_and_open_sky_a_valid_one():
    fix = _fixes(IN_CAR_PARK, 1)[0]
    assert fix[3] == 0.0
    fix = _fixes(OPEN_SKY, 1)[0]
    assert fix[3] == 1.0
    assert fix[4:6] == pytest.approx([SIGMA_H, SIGMA_V])


def test_open_sky_noise_matches_the_configured_sigmas():
    fixes = _fixes(OPEN_SKY, 2000)
    assert np.all(fixes[:, 3] == 1.0)
    _assert_noise(fixes, OPEN_SKY, np.zeros(3), np.array([SIGMA_H, SIGMA_H, SIGMA_V]))


def test_multipath_zone_adds_its_bias_and_scales_the_sigma():
    fixes = _fixes(IN_STREET, 2000)
    assert np.all(fixes[:, 3] == 1.0)
    k = MULTIPATH.sigma_scale
    np.testing.assert_allclose(fixes[:, 4:6], np.tile([k * SIGMA_H, k * SIGMA_V], (len(fixes), 1)))
    _assert_noise(fixes, IN_STREET, np.array(MULTIPATH.bias_m), k * np.array([SIGMA_H, SIGMA_H, SIGMA_V]))


def test_same_seed_gives_the_same_fixes_and_another_seed_other_ones():
    a, b, c = _fixes(OPEN_SKY, 50, seed=3), _fixes(OPEN_SKY, 50, seed=3), _fixes(OPEN_SKY, 50, seed=4)
    np.testing.assert_array_equal(a, b)
    # Independent draws: no fix of one seed repeats the other's (equality of floats from two
    # independent normal streams has probability zero).
    assert not np.any(np.all(a[:, :3] == c[:, :3], axis=1))


def _at_rest(*extra, x0=10.0):
    s = load_scenario(
        GARAGE,
        "garage_drive",
        [
            "ego.cruise_speed_mps: 0.0",
            "localization: ekf_passive",
            f"ego.path: [[{x0}, -2.0], [36.0, -2.0]]",
            "ego.start_s_m: 0.3",
            *extra,
        ],
    )
    built = build(s)
    ctx = built.diagram.CreateDefaultContext()
    built.set_initial_conditions(ctx)
    return s, built, ctx


def test_gnss_zones_outage_and_multipath():
    """In the built garage scenario: no fix in the car park, the multipath bias between the buildings."""
    s, built, ctx = _at_rest("gnss.sigma_horizontal_m: 0.01", x0=10.0)
    gnss = built.localization.gnss
    gctx = gnss.GetMyMutableContextFromRoot(ctx)
    gnss.ExecuteForcedEvents(gctx)
    assert gnss.GetOutputPort("fix").Eval(gctx)[3] == 0.0  # inside the car park
    s, built, ctx = _at_rest("gnss.sigma_horizontal_m: 0.01", x0=-15.0)
    gnss = built.localization.gnss
    gctx = gnss.GetMyMutableContextFromRoot(ctx)
    gnss.ExecuteForcedEvents(gctx)
    fix = gnss.GetOutputPort("fix").Eval(gctx)
    X = built.plant.EvalBodyPoseInWorld(built.plant.GetMyContextFromRoot(ctx), built.ego.body)
    zone = next(z for z in s.gnss.zones if z.mode == "multipath")
    assert fix[3] == 1.0
    assert fix[:2] - X.translation()[:2] == pytest.approx([0.8, -0.5], abs=0.15)  # multipath bias
    # The scenario's own bias, within 5 sigma of the zone's inflated noise (0.01 m x sigma_scale).
    assert fix[:2] - X.translation()[:2] == pytest.approx(zone.bias_m[:2], abs=5 * 0.01 * zone.sigma_scale)


def test_bad_gnss_zone_names_the_field():
    with pytest.raises(ScenarioError, match=r"gnss\.zones\[0\]\.box"):
        load_scenario(GARAGE, "garage_drive", ["gnss.zones: [{name: flat, box: [0, 0, 0, 10]}]"])
