"""A V2I link that goes silent (outage) or hands on old data (freeze), in closed loop on condition
3 (seed 003's collision case: the onboard sensors cannot see the RC car in time): the connected
policies must notice from the data's age and fall back to caution, and the summary says when."""

import pytest

from conftest import SCENARIOS
from lbdrake.control.collision_aware_controller import ControllerConfig
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate

FILE = SCENARIOS / "blind_corner.yaml"


def _run(policy, *faults, duration=3.5):
    s = load_scenario(
        FILE,
        "condition_3",
        [
            f"policy: {policy}",
            f"simulation.duration_s: {duration}",
            "perception_source: oracle",
            "localization: ground_truth",
            "faults: [" + ", ".join(faults) + "]",
        ],
    )
    return s, simulate(s, name="condition_3").outcome


@pytest.mark.parametrize("policy", ["connected", "connected_cautious"])
@pytest.mark.parametrize("kind", ["outage", "freeze"])
def test_a_link_dead_from_the_start_is_noticed_and_the_rover_does_not_collide(policy, kind):
    # Nothing ever arrives: on onboard sensing alone the rover is hit at 3.2 m/s (seed 003's
    # condition 3; ``connected`` did exactly that before it watched the link). The link has its
    # limit from the start to deliver: it counts as lost once the run is v2i_lost_s old
    # (connected), resp. v2i_fresh_s (connected_cautious).
    s, o = _run(policy, f"{{target: v2i, kind: {kind}, start_s: 0.0}}")
    assert not o.collision
    (f,) = o.faults
    cfg = ControllerConfig()
    expected = cfg.v2i_lost_s if policy == "connected" else cfg.v2i_fresh_s
    assert f["detected_s"] == pytest.approx(expected, abs=1 / s.simulation.log_rate_hz + 1e-6)
    # The caution acts (limits the speed) once it has to, not at once: the rover is far out.
    assert f["reacted_s"] is not None and f["reacted_s"] >= f["detected_s"]


def test_a_link_that_freezes_mid_run_is_noticed_when_its_data_grows_old():
    s, o = _run("connected", "{target: v2i, kind: freeze, start_s: 0.3}")
    assert not o.collision
    (f,) = o.faults
    # At 0.3 s the data handed on was at most a camera frame, two message periods (the message
    # arriving at 0.3 s is held back too) and the latency old.
    oldest = 1 / s.infrastructure_camera.rate_hz + 2 / s.v2i.rate_hz + s.v2i.latency_s
    limit = s.controller.v2i_lost_s
    assert 0.3 + limit - oldest - 1e-6 <= f["detected_s"] <= 0.3 + limit + 1 / s.simulation.log_rate_hz + 1e-6


def test_a_healthy_link_is_never_reported_lost():
    _, o = _run("connected", "{target: v2i, kind: outage, start_s: 3.0, end_s: 3.1}", duration=2.5)
    (f,) = o.faults
    assert f["detected_s"] is None and f["reacted_s"] is None


@pytest.mark.parametrize("kind", ["blackout", "freeze"])
def test_a_pole_camera_silent_from_the_start_is_no_data_not_fresh_data(kind):
    # The gate holds what the camera side had at t = 0: no frame yet, an unstamped empty list.
    # The link used to stamp it with the send time, so connected_cautious took an empty lane as
    # freshly vouched for and was hit; it is no data, caution takes over at v2i_fresh_s.
    s, o = _run("connected_cautious", f"{{target: pole_camera, kind: {kind}, start_s: 0.0, end_s: 2.5}}")
    assert not o.collision
    (f,) = o.faults
    assert f["detected_s"] == pytest.approx(s.controller.v2i_fresh_s, abs=1 / s.simulation.log_rate_hz + 1e-6)
