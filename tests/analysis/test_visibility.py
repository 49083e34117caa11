"""The feasibility analysis's visibility rules against hand computations: lidar rings on a face
from the beam table (z = h + d tan e), sight lines past the blind corner by similar triangles."""

import math

import numpy as np
import pytest

from lbdrake.analysis.model_boxes import BodyExtent, model_boxes, read_boxes
from lbdrake.analysis.visibility import (
    Occluders,
    distances_with_rings,
    lane_sight_reach,
    ring_count,
    ring_distance_intervals,
)
from lbdrake.perception.obstacle_detector import ObstacleDetectorConfig
from lbdrake.sensors.lidar import LidarConfig
from lbdrake.sensors.lidar_presets import PRESETS
from lbdrake.worlds.junction import JunctionConfig, generate, sight_line_reach_m

MOUNT_H = LidarConfig().mount.xyz[2]  # 0.586 m, seed 003's top mount
CUT = ObstacleDetectorConfig().ground_clearance_m  # 0.1 m
MIN_RINGS = ObstacleDetectorConfig().min_rings  # 3


def _beams(preset: str) -> np.ndarray:
    return np.sort(np.radians(PRESETS[preset].elevations_deg))


def _rc_car() -> BodyExtent:
    return BodyExtent.of(model_boxes("package://lbdrake/rc_car.sdf"))


def _hand_interval(e_deg: float, top: float, depth: float) -> tuple[float, float]:
    """A downward beam lands on the agent from where it meets the top face's far end (near face
    at (h - top) / tan|e| - depth) to where it meets the ground cut on the near face."""
    t = math.tan(math.radians(-e_deg))
    return (MOUNT_H - top) / t - depth, (MOUNT_H - CUT) / t


def test_the_rc_car_is_0p15_m_tall_and_0p2_m_wide():
    car = _rc_car()
    # models/rc_car.sdf: a 0.45 x 0.2 x 0.13 box centred 0.085 m up.
    assert car.top_m == pytest.approx(0.085 + 0.13 / 2)
    assert car.half_width_m == pytest.approx(0.1)
    assert car.front_m == pytest.approx(0.225)


def test_per_beam_intervals_follow_z_equals_h_plus_d_tan_e():
    top = _rc_car().top_m
    for preset in ("VLP-16", "Pandar40"):
        beams = _beams(preset)
        intervals = ring_distance_intervals(beams, MOUNT_H, CUT, top, depth_m=0.2)
        for e, (a, b) in zip(np.degrees(beams), intervals):
            if e < 0:
                assert (a, b) == pytest.approx(_hand_interval(e, top, 0.2))
            else:
                assert a > b  # level or rising beams pass over a 0.15 m car: empty


def test_a_vlp16_never_puts_three_rings_on_the_rc_car_face_at_any_range():
    # Seed 003 §2.1.2. Three rings need three consecutive 2-degree beams on the car at once:
    # the interval of beam e and that of e + 4 deg must overlap, which takes a top face at
    # least (h - top) / tan|e + 4| - (h - cut) / tan|e| deep along the sight line.
    top = _rc_car().top_m
    lows = [e for e in np.degrees(_beams("VLP-16")) if e + 4 < 0]
    depth_needed = min(_hand_interval(e + 4, top, 0.0)[0] - _hand_interval(e, top, 0.0)[1] for e in lows)
    assert depth_needed == pytest.approx(
        (MOUNT_H - top) / math.tan(math.radians(11)) - (MOUNT_H - CUT) / math.tan(math.radians(15))
    )
    assert depth_needed > 0.4
    for depth in (0.0, 2 * _rc_car().half_width_m):  # its face; its width along the sight line
        intervals = ring_distance_intervals(_beams("VLP-16"), MOUNT_H, CUT, top, depth)
        assert distances_with_rings(intervals, MIN_RINGS) == []
        assert ring_count(intervals, np.linspace(0.05, 100.0, 20001)).max() <= 2
    # Seen lengthwise (0.45 m of top face) from close in, the -15, -13 and -11 deg beams do land.
    length = _rc_car().length_m
    intervals = ring_distance_intervals(_beams("VLP-16"), MOUNT_H, CUT, top, length)
    (only,) = distances_with_rings(intervals, MIN_RINGS)
    assert only == pytest.approx((_hand_interval(-11, top, length)[0], _hand_interval(-15, top, length)[1]))


def test_a_pedestrian_gets_three_vlp16_rings_from_21_m_in():
    ped = BodyExtent.of(model_boxes("package://lbdrake/pedestrian.sdf"))
    assert ped.top_m == pytest.approx(1.7)
    intervals = ring_distance_intervals(_beams("VLP-16"), MOUNT_H, CUT, ped.top_m, 2 * ped.front_m)
    # The third ring far out is +3 deg (with -1 and +1): it leaves the 1.7 m top at
    # (1.7 - h) / tan 3 deg; -1 deg reaches the ground cut only at (h - cut) / tan 1 deg, further.
    reach = (ped.top_m - MOUNT_H) / math.tan(math.radians(3))
    assert (MOUNT_H - CUT) / math.tan(math.radians(1)) > reach
    assert distances_with_rings(intervals, MIN_RINGS) == [pytest.approx((0.0, reach))]
    assert reach == pytest.approx(21.26, abs=0.01)
    assert ring_count(intervals, [reach - 0.01, reach + 0.01]).tolist() == [3, 2]


def test_pandar40_puts_three_rings_on_the_rc_car_only_in_three_windows_beyond_3_m():
    # Issue 13 defect 1: "3-5 rings on the RC car from 4.6 m". Crossing face-on (its 0.2 m width
    # along the sight line) the 1/3-degree beams give three rings where three consecutive ones
    # overlap: from the highest's top-face start to the lowest's ground-cut end; below -6 deg
    # the spacing is 1 deg and two rings is the most until close in.
    car = _rc_car()
    depth = 2 * car.half_width_m
    intervals = ring_distance_intervals(_beams("Pandar40"), MOUNT_H, CUT, car.top_m, depth)
    far = [iv for iv in distances_with_rings(intervals, MIN_RINGS) if iv[0] > 3.0]
    triples = [(-6.0, -5.33), (-5.67, -5.0), (-5.33, -4.67)]  # (lowest, highest) of each
    hand = [(_hand_interval(hi, car.top_m, depth)[0], _hand_interval(lo, car.top_m, depth)[1]) for lo, hi in triples]
    assert far == [pytest.approx(iv) for iv in hand]
    assert hand[0][0] < 4.6 < hand[0][1]
    assert hand[-1][1] == pytest.approx(0.486 / math.tan(math.radians(5.33)))  # 5.21 m: the farthest
    assert ring_count(intervals, [4.6, 4.7]).tolist() == [3, 2]
    # Seen obliquely (its 0.45 m length along the sight line) four land at 4.6 m: -6 to -5 deg.
    oblique = ring_distance_intervals(_beams("Pandar40"), MOUNT_H, CUT, car.top_m, car.length_m)
    on_it = [
        e
        for e in PRESETS["Pandar40"].elevations_deg
        if e < 0
        and _hand_interval(e, car.top_m, car.length_m)[0] <= 4.6 <= _hand_interval(e, car.top_m, car.length_m)[1]
    ]
    assert sorted(on_it) == [-6.0, -5.67, -5.33, -5.0]
    assert ring_count(oblique, [4.6]).tolist() == [4]


def _corner_occluders(config: JunctionConfig) -> Occluders:
    return Occluders.of(read_boxes(generate(config).sdf))


@pytest.mark.parametrize("side", ["left", "right"])
def test_the_lane_is_in_sight_up_to_the_similar_triangles_reach(side):
    # Sensor at x = -2 on the rover's path, the inside corner's vertex at (0, 0.75), the lane at
    # x = 1.75: the sight line through the vertex reaches y = 0.75 (1.75 + 2) / 2.
    config = JunctionConfig(hidden_side=side)
    sign = 1.0 if side == "left" else -1.0
    occ = _corner_occluders(config)
    reach = lane_sight_reach(occ, (-2.0, 0.0, MOUNT_H), 1.75, sign, height_m=0.1, y_max=12.0)
    assert reach == pytest.approx(0.75 * (1.75 + 2.0) / 2.0, abs=1e-6)
    assert reach == pytest.approx(sight_line_reach_m(config, (-2.0, 0.0), 1.75), abs=1e-6)
    # Just inside the reach the segment clears the vertex; just beyond, the wall hides the lane.
    pts = np.array([[1.75, sign * (reach - 1e-4), 0.1], [1.75, sign * (reach + 1e-4), 0.1]])
    assert occ.clear(np.array([-2.0, 0.0, MOUNT_H]), pts).tolist() == [True, False]


def test_a_deeper_setback_sees_further_and_the_camera_looks_over_the_wall():
    occ = _corner_occluders(JunctionConfig(setback_m=1.5))
    assert lane_sight_reach(occ, (-2.0, 0.0, MOUNT_H), 1.75, 1.0, 0.1, 12.0) == pytest.approx(1.5 * 3.75 / 2, abs=1e-6)
    # A sight line above the 2 m walls is not blocked by them (the pole camera's is at 2.5 m).
    hidden = np.array([1.75, 6.0, 0.1])
    assert not occ.clear(np.array([-2.0, 0.0, MOUNT_H]), hidden)
    assert occ.clear(np.array([-2.0, 0.0, 30.0]), hidden)
