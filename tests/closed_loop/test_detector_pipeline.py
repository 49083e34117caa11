"""The rover's detector pipeline closed-loop with a lidar faster than its processing latency: seed
003's condition 3 with a Pandar40 (20 Hz, 0.1 s detection latency), the onboard policy on the
simulated sensors and the EKF. Every scan must come through (the detector's output keeps
changing), and the RC car must be found by the rover's own sensors no later than physics allows:
once it is in line of sight past the inside corner and inside the ranges at which the Pandar40's
beam table puts min_rings rings on it above the ground cut, plus the pipeline's latencies."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate

FILE = SCENARIOS / "blind_corner.yaml"
# A bumper-height mount at the rover's front: the RC car's 5 cm band above the ground cut then
# falls into the Pandar40's 1/3 degree fan (at the default 0.586 m it falls below -5.67 degrees,
# where the beams are 1 degree apart, and never gets three rings). Lidar alone (no stereo), so
# that what finds the car is the lidar pipeline.
MOUNT_XYZ = [0.32, 0.0, 0.3]
OVERRIDES = [
    "policy: onboard",
    "perception_source: sensors",
    "localization: ekf",
    "ego.lidars[0].preset: Pandar40",
    f"ego.lidars[0].mount.xyz: {MOUNT_XYZ}",
    "ego.stereo.enabled: false",
    "simulation.duration_s: 2.0",
]


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(FILE, "condition_3", OVERRIDES)


@pytest.fixture(scope="module")
def car_top(scenario) -> float:
    """The RC car's height, from its model's geometry (the oracle samples its shapes)."""
    return next(t for t in build(scenario).perception.targets if t.name == "rc_car").z_range[1]


def rings_on(elevations_rad, mount_z, r, bottom, top) -> int:
    """Beams of a lidar at height mount_z that cross a vertical band [bottom, top] at range r."""
    lo, hi = math.atan2(bottom - mount_z, r), math.atan2(top - mount_z, r)
    return int(np.count_nonzero((elevations_rad >= lo) & (elevations_rad <= hi)))


def ring_window(elevations_rad, mount_z, bottom, top, min_rings) -> tuple[float, float]:
    """The widest interval of ranges (1 cm grid, 0.3-20 m) at every one of which at least
    min_rings beams cross the band: a face of the car there shows min_rings rings."""
    rs = np.arange(0.3, 20.0, 0.01)
    ok = np.array([rings_on(elevations_rad, mount_z, r, bottom, top) >= min_rings for r in rs] + [False])
    best, start = (0.0, 0.0), None
    for i, good in enumerate(ok):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if rs[i - 1] - rs[start] > best[1] - best[0]:
                best = (float(rs[start]), float(rs[i - 1]))
            start = None
    return best


def test_pandar40_ring_range_on_the_rc_car_from_the_beam_table(scenario, car_top):
    # The numbers the closed-loop test below rests on: at this mount the car's band above the
    # ground cut holds min_rings rings from 1 m out to a few metres; at the default mount never.
    spec = scenario.ego.lidars[0].resolved()
    e = np.radians(np.asarray(spec.elevations_deg, float))
    cut, need = scenario.obstacle_detector.ground_clearance_m, scenario.obstacle_detector.min_rings
    assert car_top == pytest.approx(0.15, abs=0.005)  # rc_car.sdf: 0.45 x 0.2 x 0.15 m (sampled)
    r_in, r_out = ring_window(e, MOUNT_XYZ[2], cut, car_top, need)
    # Three 1/3 degree steps fit into the 5 cm band out to 0.05 / (3 * 1/3 deg) = 2.9 m; closer
    # than (0.3 - 0.1) / tan(5.67 deg) = 2.0 m the band drops below the fine fan.
    assert r_in < 2.0 and 2.86 <= r_out < 3.5
    assert ring_window(e, 0.586, cut, car_top, need) == (0.0, 0.0)


def _car_in_view(built, series):
    """Per logged time: (t, lidar position, the RC car's footprint corners, which of them are in
    line of sight of the lidar past the inside corner: the corner of the wall along the rover's
    road nearest its path; nothing else stands in the way in condition 3)."""
    ((_, c, _, half),) = [f for f in built.static_footprints if f[0].endswith("inside_corner_wall_along_rover_road")]
    corner = np.array([c[0] + half[0], c[1] - half[1]])
    car = next(t for t in built.perception.targets if t.name == "rc_car")
    t_ego, ego = series["ego_state"]
    t_car, car_state = series["rc_car_state"]
    for k, t in enumerate(t_car):
        x, y, yaw = (np.interp(t, t_ego, ego[i]) for i in range(3))
        p_L = np.array([x, y]) + MOUNT_XYZ[0] * np.array([math.cos(yaw), math.sin(yaw)])
        cx, cy, cyaw = car_state[:3, k]
        u, w = np.array([math.cos(cyaw), math.sin(cyaw)]), np.array([-math.sin(cyaw), math.cos(cyaw)])
        corners = [
            np.array([cx, cy]) + a * car.half_extents[0] * u + b * car.half_extents[1] * w
            for a in (1, -1)
            for b in (-1, 1)
        ]  # the front two first
        ray = corner - p_L
        seen = [ray[0] * (q - p_L)[1] - ray[1] * (q - p_L)[0] <= 0 for q in corners]
        yield float(t), p_L, corners, seen


def _first_visible_within(built, series, window) -> float:
    """The first logged time at which the RC car's whole front face is in view at ranges inside
    ``window``."""
    for t, p_L, corners, seen in _car_in_view(built, series):
        if all(seen[:2]) and all(window[0] <= np.linalg.norm(q - p_L) <= window[1] for q in corners[:2]):
            return t
    raise AssertionError("the RC car never came into view within the ring window")


def _first_in_line_of_sight(built, series) -> float:
    return next(t for t, _, _, seen in _car_in_view(built, series) if any(seen))


def test_condition_3_pandar40_every_scan_comes_through_and_the_car_is_found_in_time(scenario, car_top):
    s = scenario
    spec = s.ego.lidars[0].resolved()
    period = 1.0 / spec.rotation_rate_hz
    latency = s.obstacle_detector.processing_latency_s
    assert latency > period  # the case a single pending result never delivers
    # The detector's output through the first second, sampled every scan period once the first
    # scan can be out (captured at one period, released after the latency or the next tick):
    # every sample shows a newer scan than the one before.
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    sim.Initialize()
    dctx = built.detector.GetMyContextFromRoot(ctx)
    newest = []
    for t in np.arange(2 * period + latency, 1.0, period):
        sim.AdvanceTo(t)
        newest.append(max((o.stamp for o in built.detector.GetOutputPort("obstacles").Eval(dctx)), default=None))
    assert None not in newest, f"the detector had released nothing at sample {newest.index(None)}: {newest}"
    assert all(b > a for a, b in zip(newest, newest[1:])), newest
    # The RC car, found by the onboard sensors no later than when it was in view within the
    # ring window, plus: the sweep reaching it and the revolution ending (2 periods), the wait
    # for the detector's tick (a period), the processing latency, the recorder's sampling period;
    # and no earlier than any part of it was in line of sight plus the processing latency (less
    # one log period, the resolution of the logged poses).
    r = simulate(s, name="pandar40")
    o = r.outcome
    e = np.radians(np.asarray(spec.elevations_deg, float))
    window = ring_window(
        e, MOUNT_XYZ[2], s.obstacle_detector.ground_clearance_m, car_top, s.obstacle_detector.min_rings
    )
    t_in_view = _first_visible_within(r.built, r.series, window)
    assert o.onboard_found_s is not None
    assert o.onboard_found_s <= t_in_view + 3 * period + latency + 1.0 / s.controller.rate_hz
    t_sight = _first_in_line_of_sight(r.built, r.series)
    assert o.onboard_found_s >= t_sight + latency - 1.0 / s.simulation.log_rate_hz
