"""The oracle reference honours the lidar's horizontal field of view in closed loop: with a 120 deg
solid-state lidar (Livox HAP) on condition 3 of the blind corner, an agent coming down the hidden
arm is first observable when it enters the lidar's sector with a line of sight past the corner,
not when the corner first uncovers it (issue 13, defect 5)."""

import math

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.builder import oracle_config
from lbdrake.scenario import load_scenario, validate_scenario
from lbdrake.sensors.lidar import LidarConfig
from lbdrake.sim.runner import simulate

FILE = SCENARIOS / "blind_corner.yaml"
# models/moving_obstacle.sdf: a 0.6 x 0.5 x 0.96 m cart; every lidar ring between the ground cut
# and its top crosses it, so the rings never decide when it is first seen, only the geometry does.
CART = "package://lbdrake/moving_obstacle.sdf"
# models/blind_corner.sdf, inside_corner_wall_along_rover_road: x <= 0, y >= 0.75 (2 m tall, above
# the lidar): the corner the sight lines into the hidden arm pass.
WALL_CORNER = (0.0, 0.75)


def _sees_past_the_corner(p_L: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Per time, does the segment from the lidar p_L (T, 2) to the point p (T, 2) pass in front of
    the wall corner (below y = 0.75 where it crosses x = 0)? Once the lidar is past x = 0 the wall
    is behind it."""
    cx, cy = WALL_CORNER
    behind = p_L[:, 0] < cx
    y_at_corner = p_L[:, 1] + (p[:, 1] - p_L[:, 1]) * (cx - p_L[:, 0]) / (p[:, 0] - p_L[:, 0])
    return ~behind | (y_at_corner < cy)


def _first_in_view(s, built, fov_center_deg: float) -> tuple[float, float]:
    """The first time the cart's nearest point (its front corner on the rover's far side: the
    least azimuth and the lowest sight line) is in line of sight, and the first time it is also
    inside the lidar's sector, from both start positions and speeds, the paths, the mount and
    the preset's half angle."""
    ego, cart = built.ego, built.agents[0]
    t = np.arange(0.0, s.simulation.duration_s, 1e-3)
    # start_s_m is the arc length of the front; the body origin is half_length behind it.
    s_ego = s.ego.start_s_m - ego.half_length + s.ego.cruise_speed_mps * t
    heading_ego = ego.path.headings_at(s_ego)
    mount = np.asarray(s.ego.lidars[0].mount.xyz[:2])
    c, n = np.cos(heading_ego), np.sin(heading_ego)
    p_L = ego.path.points_at(s_ego) + np.column_stack([c * mount[0] - n * mount[1], n * mount[0] + c * mount[1]])
    s_front = s.agents[0].start_s_m + s.agents[0].speed_mps * t
    h = cart.path.headings_at(s_front)
    # The cart drives -y: its left side faces +x, away from the rover's lane start.
    corner = cart.path.points_at(s_front) + cart.half_width * np.column_stack([-np.sin(h), np.cos(h)])
    d = corner - p_L
    sector_axis = heading_ego + math.radians(s.ego.lidars[0].mount.rpy_deg[2] + fov_center_deg)
    off_axis = (np.arctan2(d[:, 1], d[:, 0]) - sector_axis + math.pi) % (2 * math.pi) - math.pi
    half = math.radians(s.ego.lidars[0].resolved().horizontal_fov_deg) / 2
    in_sight = _sees_past_the_corner(p_L, corner)
    in_view = (np.abs(off_axis) <= half) & in_sight
    assert in_view.any(), "the cart never enters the field of view in this run"
    return float(t[np.argmax(in_sight)]), float(t[np.argmax(in_view)])


@pytest.mark.parametrize("fov_center_deg", [0.0, -10.0])
def test_a_forward_lidar_first_observes_the_agent_when_it_enters_the_sector(fov_center_deg):
    s = load_scenario(
        FILE,
        "condition_3",
        ["perception_source: oracle", "localization: ground_truth", "policy: onboard", "simulation.duration_s: 1.6"],
    )
    s.ego.lidars[0] = LidarConfig(preset="Livox-HAP", fov_center_deg=fov_center_deg)
    s.agents[0].name, s.agents[0].model = "cart", CART
    validate_scenario(s)
    result = simulate(s, name="condition_3_livox")
    t_in_sight, t_in_view = _first_in_view(s, result.built, fov_center_deg)
    # The corner uncovers the cart at least a capture earlier (a 360 deg lidar would see it
    # then): the field of view, not the wall, decides here.
    period = 1.0 / oracle_config(s).onboard_rate_hz
    assert math.ceil(t_in_sight / period) * period < t_in_view
    first = result.outcome.threat_first_observable_s
    assert result.outcome.threat == "cart" and first is not None
    # The oracle captures at multiples of its period: the first capture at or after entry.
    assert t_in_view <= first <= t_in_view + period + 1e-9
