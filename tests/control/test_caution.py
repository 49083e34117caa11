"""The caution computation (lbdrake/control/caution.py), by hand: stopping short, getting
through before a phantom, committed and past; and the controller applying exactly it."""

import dataclasses as dc
import math

import pytest

from lbdrake.control.caution import (
    CLEAR_EXTRA_M,
    Phantom,
    RoverLimits,
    camera_vouched_m,
    caution_limit,
    detection_delay_s,
    lane_vouched_m,
    stop_short_speed,
    time_to_drive,
)

ROVER = RoverLimits(response_s=0.2, decel_mps2=4.0, accel_mps2=1.0, cruise_mps=1.2, half_length_m=0.3, half_width_m=0.2)
RC_CAR = Phantom(speed_mps=3.0, half_width_m=0.15)


@pytest.mark.parametrize("room", [0.0, 0.3, 1.0, 4.0])
def test_stop_short_speed_stops_in_exactly_the_room(room):
    v = stop_short_speed(room, ROVER)
    assert v * ROVER.response_s + v * v / (2 * ROVER.decel_mps2) == pytest.approx(room, abs=1e-12)


def test_time_to_drive_is_response_then_comfort_acceleration_then_cruise():
    # From rest: nothing during the response, then s = a t^2 / 2 up to cruise (0.72 m), then cruise.
    assert time_to_drive(0.5, 0.0, ROVER) == pytest.approx(0.2 + math.sqrt(2 * 0.5 / 1.0))
    assert time_to_drive(2.0, 0.0, ROVER) == pytest.approx(0.2 + 1.2 / 1.0 + (2.0 - 0.72) / 1.2)
    assert time_to_drive(0.1, 1.0, ROVER) == pytest.approx(0.1)  # inside the response distance


def test_a_short_view_limits_to_stopping_short_a_long_one_lets_it_through():
    D = 2.0  # front to the conflict point
    lim = caution_limit(D, 0.5, 1.0, ROVER, RC_CAR, margin_m=0.3)
    room = D - RC_CAR.half_width_m - 0.3
    assert lim.binding == "stop short" and lim.room_m == pytest.approx(room)
    assert lim.speed_mps == pytest.approx(stop_short_speed(room, ROVER))
    # Seeing enough lane for the phantom to need longer than the rover takes to get its rear through.
    clear = D - RC_CAR.half_width_m + 2 * 0.3 + 2 * 0.15 + CLEAR_EXTRA_M
    need = RC_CAR.speed_mps * time_to_drive(clear, 1.0, ROVER) + ROVER.half_width_m
    assert caution_limit(D, need + 0.01, 1.0, ROVER, RC_CAR, 0.3).binding == "through"
    assert caution_limit(D, need - 0.01, 1.0, ROVER, RC_CAR, 0.3).binding == "stop short"


def test_too_close_to_stop_it_is_committed_and_past_the_lane_there_is_no_limit():
    assert caution_limit(0.3, 0.0, 1.0, ROVER, RC_CAR, 0.3).binding == "committed"  # D = 0.15 < margin
    assert caution_limit(0.3, 0.0, 0.0, ROVER, RC_CAR, 0.3).binding == "stop short"  # standing: it may wait
    assert caution_limit(-2.0, 0.0, 1.0, ROVER, RC_CAR, 0.3).binding == "past"
    assert math.isinf(caution_limit(-2.0, 0.0, 1.0, ROVER, RC_CAR, 0.3).speed_mps)


@pytest.mark.parametrize("room", [0.0, 0.5, 2.0])
def test_stopping_short_counts_the_time_to_learn_of_the_phantom(room):
    # Seen as it comes into view, known detection_s later, braked response_s after that:
    # v (t_d + t_r) + v^2 / (2 a) = room exactly.
    late = dc.replace(ROVER, detection_s=0.4)
    v = stop_short_speed(room, late)
    assert v * (0.4 + 0.2) + v * v / (2 * 4.0) == pytest.approx(room, abs=1e-12)
    assert v <= stop_short_speed(room, ROVER)
    # Getting through does not wait for a detection: the phantom's arrival sets it.
    assert time_to_drive(2.0, 1.0, late) == time_to_drive(2.0, 1.0, ROVER)


def test_the_pole_camera_vouches_for_its_coverage_less_what_a_phantom_covers_meanwhile():
    # 12 m seen, data 0.5 s old, 0.1 s to confirm: an RC car at 3 m/s may be 1.8 m into it.
    assert camera_vouched_m(12.0, 0.5, 0.1, RC_CAR) == pytest.approx(12.0 - 3.0 * 0.6)


def test_a_phantom_is_known_only_once_it_has_wholly_come_into_view():
    # A 0.45 m RC car at 3 m/s shows all of itself 0.15 s after its front: until then its visible
    # centroid outruns it and its velocity cannot be trusted.
    long_car = Phantom(speed_mps=3.0, half_width_m=0.15, half_length_m=0.225)
    assert long_car.emerging_s == pytest.approx(0.15)
    lim = caution_limit(2.0, 0.5, 1.0, ROVER, long_car, 0.3)
    v = lim.speed_mps
    assert v * (0.15 + 0.2) + v * v / (2 * 4.0) == pytest.approx(lim.room_m, abs=1e-12)


def test_the_soonest_channel_to_learn_of_the_phantom_sets_the_detection_delay():
    # A walker at 1.4 m/s; the lidar learns of a phantom 0.4 s after it is wholly in its view,
    # the stereo camera 0.5 s after. Whichever sees to the onboard view's edge sees it first
    # there; the other only once it has walked the lane between.
    walker = Phantom(speed_mps=1.4, half_width_m=0.3, half_length_m=0.15)
    lat = (0.4, 0.5)
    assert detection_delay_s(3.0, (3.0, 2.0), lat, walker, 9.9) == pytest.approx(0.4)
    # The stereo camera sees farther: 0.5 s, unless the lidar, 0.14 m short, sees it sooner.
    assert detection_delay_s(3.0, (1.0, 3.0), lat, walker, 9.9) == pytest.approx(0.5)
    assert detection_delay_s(3.0, (2.86, 3.0), lat, walker, 9.9) == pytest.approx(0.14 / 1.4 + 0.4)
    # A channel that sees none of the lane never learns of it (the lidar, of an RC car).
    assert detection_delay_s(1.8, (0.0, 1.8), lat, walker, 9.9) == pytest.approx(0.5)
    # None sees any, or the lengths are unknown: the slowest channel's latency.
    assert detection_delay_s(0.0, (0.0, 0.0), lat, walker, 0.5) == 0.5
    assert detection_delay_s(3.0, (), (), walker, 0.5) == 0.5
    # caution_limit stops short from the given delay: v (t_e + t_d + t_r) + v^2 / (2 a) = room.
    lim = caution_limit(2.0, 3.0, 1.0, ROVER, walker, 0.3, detection_s=0.4)
    v = lim.speed_mps
    assert v * (walker.emerging_s + 0.4 + 0.2) + v * v / (2 * 4.0) == pytest.approx(lim.room_m, abs=1e-12)
    # A phantom no channel can ever learn of is stopped short of from rest only.
    assert stop_short_speed(2.0, ROVER, detection_s=math.inf) == 0.0


def test_the_lane_vouched_for_is_the_longer_of_the_onboard_view_and_the_cameras_aging_data():
    # The camera's 12 m, 0.5 s old, 0.1 s to confirm: 10.2 m for an RC car at 3 m/s.
    assert lane_vouched_m(0.8, 12.0, 0.5, 0.1, RC_CAR) == pytest.approx(12.0 - 3.0 * 0.6)
    assert lane_vouched_m(11.0, 12.0, 0.5, 0.1, RC_CAR) == 11.0
    # No camera on this lane, or no data of an age (never any, or distrusted): onboard only.
    assert lane_vouched_m(0.8, None, 0.5, 0.1, RC_CAR) == 0.8
    assert lane_vouched_m(0.8, 12.0, math.inf, 0.1, RC_CAR) == 0.8
