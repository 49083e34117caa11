"""How long each perception channel takes from an agent entering its view to the controller
acting on it, from the configs: named terms (``Latency``) per channel (``channel_latencies``).

The lidar counts one scan period for the scan to complete; the stereo camera's points reach the
detector with the next lidar scan (lidar_stereo_fusion.py), so its latency adds a stereo frame
and a scan period; both count the tracker's confirmation (``detections_to_trust`` scans) and the
detector's processing. The pole camera counts a frame, its tracker's ``confirm_hits`` - 1 more
frames, its processing and the V2I link (message period, latency and jitter). Every channel ends
with one control period. analysis/feasibility.py times first observations with these;
control/caution.py's speed limit counts each onboard channel's (``channel_detection_s``) from
when a phantom enters that channel's own view."""

from __future__ import annotations

import dataclasses as dc


@dc.dataclass(frozen=True)
class Latency:
    """A pipeline's latency as named terms (s), so that a table can say what it is made of."""

    terms: tuple[tuple[str, float], ...]

    @property
    def total_s(self) -> float:
        return float(sum(v for _, v in self.terms))

    def describe(self) -> str:
        return " + ".join(f"{name} {v:.3f}" for name, v in self.terms) + f" = {self.total_s:.3f} s"


def channel_latencies(scenario) -> dict[str, Latency]:
    """Per channel name, the pipeline latency of the scenario's perception source."""
    s = scenario
    control = ("control period", 1.0 / s.controller.rate_hz)
    cam = s.infrastructure_camera
    v2i = [("V2I message period", 1.0 / s.v2i.rate_hz), ("V2I latency", s.v2i.latency_s + s.v2i.jitter_s)]
    if s.perception_source == "oracle":
        oracle = s.oracle.resolved(s.ego.lidars[0].resolved().rotation_rate_hz, s.obstacle_detector)
        onboard = Latency(
            (("capture period", 1.0 / oracle.onboard_rate_hz), ("onboard latency", oracle.onboard_latency_s), control)
        )
        return {
            "lidar": onboard,
            "stereo": onboard,
            "pole_camera": Latency(
                (
                    ("camera frame", 1.0 / cam.rate_hz),
                    ("camera processing", s.oracle.camera_processing_s),
                    *v2i,
                    control,
                )
            ),
        }
    scan = 1.0 / s.ego.lidars[0].resolved().rotation_rate_hz
    det = s.obstacle_detector
    confirm = ("track confirmation", det.tracker.detections_to_trust * scan)
    processing = ("detector processing", det.processing_latency_s)
    cam_det = cam.detector
    return {
        "lidar": Latency((("scan completes", scan), confirm, processing, control)),
        "stereo": Latency(
            (("stereo frame", 1.0 / s.ego.stereo.rate_hz), ("next lidar scan", scan), confirm, processing, control)
        ),
        "pole_camera": Latency(
            (
                ("camera frame", 1.0 / cam.rate_hz),
                ("track confirmation", (cam_det.tracker.confirm_hits - 1) / cam.rate_hz),
                ("camera processing", float(getattr(cam_det, "processing_latency_s", 0.0))),
                *v2i,
                control,
            )
        ),
    }


def stereo_used(scenario) -> bool:
    """Whether the rover's obstacles come from its stereo camera too: on the sensor stack when it
    is enabled, on the oracle reference when it models it."""
    s = scenario
    return s.ego.stereo.enabled and (s.perception_source != "oracle" or s.oracle.model_stereo)


def onboard_detection_s(scenario) -> float:
    """From a hidden agent entering the onboard sensors' view to its trusted track reaching the
    controller, less the control period (the controller's response time counts that): the
    slower of the lidar and, when it is used, the stereo channel."""
    s = scenario
    lat = channel_latencies(s)
    names = ["lidar", "stereo"] if stereo_used(s) else ["lidar"]
    return max(lat[n].total_s for n in names) - 1.0 / s.controller.rate_hz


def channel_detection_s(scenario, names) -> tuple[float, ...]:
    """Per onboard channel name (the occlusion monitor's ``channel_names``): from a hidden agent
    wholly in that channel's view to its trusted track at the controller, less the control period
    (the response time counts it). What control/caution.py's ``detection_delay_s`` takes."""
    lat = channel_latencies(scenario)
    control = 1.0 / scenario.controller.rate_hz
    return tuple(lat[n].total_s - control for n in names)


def pole_camera_confirmation_s(scenario) -> float:
    """How long an agent must be in the pole camera's view before its V2I reports carry it: a
    frame to be captured, the tracker's confirmation and the camera's processing (the link's own
    delay is in the data's age)."""
    lat = channel_latencies(scenario)["pole_camera"]
    skip = {"V2I message period", "V2I latency", "control period"}
    return float(sum(v for name, v in lat.terms if name not in skip))
