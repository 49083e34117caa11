"""Occlusion-aware caution, as one computation: the speed limit a hidden approach sets.

A phantom agent waits just beyond what the rover can vouch for of the approach's lane (``seen``,
metres along the lane from the conflict point), moving at ``phantom.speed_mps``. The rover is
safe when it either gets its rear through the conflict before the phantom could reach the
rover's side, or can stop ``margin_m`` short of the phantom's lane once it could know of it:
v (t_e + t_d + t_r) + v^2 / (2 a) <= room, with t_e the time the phantom takes to come wholly into
view (its length at its speed), t_d the perception pipeline's latency from then to its trusted
track at the controller (the soonest onboard channel's, from when the phantom enters its own
view: ``detection_delay_s``), t_r the response time.
The collision-aware controller applies the limit at run time (``caution_speed``) and
``lbdrake safe-speed`` (analysis/safe_speed.py) draws it along a path: the same functions, so the
two cannot disagree."""

from __future__ import annotations

import dataclasses as dc
import math


@dc.dataclass(frozen=True)
class Phantom:
    """The agent assumed at the edge of the observed lane; ``half_length_m``: along its lane."""

    speed_mps: float
    half_width_m: float
    half_length_m: float = 0.0

    @property
    def emerging_s(self) -> float:
        """How long it takes to come wholly into view once its front is: until then its visible
        part's centroid runs ahead of its body, and a tracker cannot trust its velocity."""
        return 2.0 * self.half_length_m / max(self.speed_mps, 1e-6)


@dc.dataclass(frozen=True)
class RoverLimits:
    """What the rover can do: its response time (dead time + lag + a control period), braking
    deceleration, comfort acceleration, cruise speed, footprint half length and half width; and
    how late it learns of an agent that comes into its sensors' view (``detection_s``: the
    slowest onboard channel's, perception/pipeline_latency.py's ``onboard_detection_s``; what
    caution counts where the channels' own views are not known: ``detection_delay_s``)."""

    response_s: float
    decel_mps2: float
    accel_mps2: float
    cruise_mps: float
    half_length_m: float
    half_width_m: float
    detection_s: float = 0.0


# Extra length the rover's rear must be past the phantom's lane to count as through (m).
CLEAR_EXTRA_M = 0.2
# Below this speed the rover counts as standing (it may still go from a stop).
MOVING_MPS = 0.05


@dc.dataclass(frozen=True)
class CautionLimit:
    """The limit one approach sets at one state, and why: ``binding`` is "through" (it clears
    before a phantom could come: no limit), "committed" (too close to stop short: it goes on),
    "past" (its rear is past the lane), or "stop short" (``speed_mps`` is the fastest speed from
    which it still stops ``margin_m`` short)."""

    speed_mps: float
    binding: str
    room_m: float
    phantom_arrival_s: float


def time_to_drive(d: float, v0: float, rover: RoverLimits) -> float:
    """Time to cover d from speed v0: the response time at v0, then the comfort acceleration up
    to cruise (what the rover does once caution lets it go)."""
    a = rover.accel_mps2
    v_top = max(rover.cruise_mps, v0)
    rest = d - v0 * rover.response_s
    if rest <= 0.0:
        return d / max(v0, 1e-9)
    if v_top <= 0.0:
        return math.inf  # standing, with nothing to speed up to
    d_acc = (v_top * v_top - v0 * v0) / (2 * a)
    if rest <= d_acc:
        return rover.response_s + (math.sqrt(v0 * v0 + 2 * a * rest) - v0) / a
    return rover.response_s + (v_top - v0) / a + (rest - d_acc) / v_top


def detection_delay_s(
    onboard_seen_m: float, channel_seen_m, channel_detection_s, phantom: Phantom, fallback_s: float
) -> float:
    """From a phantom's front entering the onboard sensors' view (at ``onboard_seen_m`` along its
    lane: what they vouch for together) to its trusted track at the controller, less the
    emergence: the soonest of the onboard channels' (t_d). Channel c vouches for
    ``channel_seen_m[c]`` of the lane by itself and takes ``channel_detection_s[c]`` from an
    agent wholly in its view; the phantom comes into its view once it has covered the lane
    between, so a slower channel that sees farther (stereo, 0.5 s) can still learn of it before a
    quicker one (lidar, 0.4 s) that sees less. A channel that sees none of the lane is not
    counted (the lidar never sees an RC car); with none seeing any, or no lengths known, the
    slowest channel's ``fallback_s`` (rover.detection_s) from when the lane comes into view.

    Lane vouched for beyond the onboard view (the pole camera's aging data) adds no detection:
    the phantom waits at its edge, and caution, evaluated again every control period, applies
    this delay once the two edges meet -- the rover slows before then to what it needs there."""
    if not len(channel_detection_s):
        return fallback_s
    u = max(phantom.speed_mps, 1e-6)
    times = [
        max(onboard_seen_m - l_c, 0.0) / u + t_c for l_c, t_c in zip(channel_seen_m, channel_detection_s) if l_c > 0.0
    ]
    return min(times, default=fallback_s)


def stop_short_speed(
    room_m: float, rover: RoverLimits, emerging_s: float = 0.0, detection_s: float | None = None
) -> float:
    """The fastest speed v with v (t_e + t_d + t_r) + v^2 / (2 a) <= room: the phantom comes
    wholly into view t_e after its front does, is known t_d later (``detection_s``, default
    rover.detection_s), and braked for t_r after that (0 when it is never known)."""
    t_d = rover.detection_s if detection_s is None else detection_s
    if not math.isfinite(t_d):
        return 0.0
    a, tr = rover.decel_mps2, emerging_s + t_d + rover.response_s
    return -a * tr + math.sqrt((a * tr) ** 2 + 2 * a * max(room_m, 0.0))


def caution_limit(
    distance_to_conflict_m: float,
    seen_m: float,
    speed_mps: float,
    rover: RoverLimits,
    phantom: Phantom,
    margin_m: float,
    detection_s: float | None = None,
) -> CautionLimit:
    """The limit of one approach: ``distance_to_conflict_m`` from the rover's front to the
    conflict point along its path, ``seen_m`` of the lane vouched for, at ``speed_mps``;
    ``detection_s``: t_d there (``detection_delay_s``; default rover.detection_s)."""
    D = distance_to_conflict_m - phantom.half_width_m  # to where the phantom's lane begins
    clear = D + 2 * rover.half_length_m + 2 * phantom.half_width_m + CLEAR_EXTRA_M
    # Until the phantom, from the edge of what is observed, reaches the rover's side.
    t_phantom = max(seen_m - rover.half_width_m, 0.0) / max(phantom.speed_mps, 1e-6)
    if clear < 0:
        return CautionLimit(math.inf, "past", D, t_phantom)
    if D < margin_m and speed_mps > MOVING_MPS:
        return CautionLimit(math.inf, "committed", D, t_phantom)
    if time_to_drive(clear, speed_mps, rover) < t_phantom:
        return CautionLimit(math.inf, "through", D, t_phantom)
    room = max(D - margin_m, 0.0)
    return CautionLimit(stop_short_speed(room, rover, phantom.emerging_s, detection_s), "stop short", room, t_phantom)


def camera_vouched_m(coverage_m: float, data_age_s: float, confirmation_s: float, phantom: Phantom) -> float:
    """Lane (m) the pole camera's data still vouches for: its coverage less how far a phantom
    could have come since the newest data's capture (``data_age_s``) and while the camera would
    still be confirming it (``confirmation_s``: perception/pipeline_latency.py)."""
    return coverage_m - phantom.speed_mps * (data_age_s + confirmation_s)


def lane_vouched_m(
    onboard_m: float, camera_coverage_m: float | None, camera_age_s: float, confirmation_s: float, phantom: Phantom
) -> float:
    """Lane (m) a phantom cannot be on: what the onboard sensors vouch for, or, where the pole
    camera covers the lane (``camera_coverage_m``; None: it does not) and its data has an age
    (finite), what that data still vouches for, whichever is longer."""
    if camera_coverage_m is None or not math.isfinite(camera_age_s):
        return onboard_m
    return max(onboard_m, camera_vouched_m(camera_coverage_m, camera_age_s, confirmation_s, phantom))
