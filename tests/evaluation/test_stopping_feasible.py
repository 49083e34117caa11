"""seed003.stopping_feasible finds the conflict where the agent's path crosses the rover's, in
any orientation (it used to assume the rover drives along y = 0)."""

from types import SimpleNamespace

import numpy as np
import pytest

from lbdrake.control.path import Path
from lbdrake.evaluation.seed003 import stopping_feasible
from lbdrake.vehicle.vehicle_forces import VehicleDynamicsConfig, stopping_distance


@pytest.mark.parametrize("heading", ["x", "y"])
def test_room_is_measured_to_where_the_agent_path_crosses_the_rover_path(heading):
    v, half_len, agent_half = 1.2, 0.3, 0.225
    if heading == "x":  # rover drives +x at y = 0, agent comes down x = 5
        rover, agent = Path([[0.0, 0.0], [10.0, 0.0]]), Path([[5.0, 4.0], [5.0, -8.0]])
        ego_state = [0.0, 0.0, 0.0, v, 0.0, 0.0]
    else:  # the same junction turned by 90 deg: rover drives +y, agent along y = 5
        rover, agent = Path([[0.0, 0.0], [0.0, 10.0]]), Path([[-4.0, 5.0], [8.0, 5.0]])
        ego_state = [0.0, 0.0, np.pi / 2, 0.0, v, 0.0]
    dyn = VehicleDynamicsConfig()
    built = SimpleNamespace(
        scenario=SimpleNamespace(
            v2i=SimpleNamespace(latency_s=0.1), ego=SimpleNamespace(dynamics=dyn), friction_mu=0.85
        ),
        ego=SimpleNamespace(path=rover, half_length=half_len),
        agents=[SimpleNamespace(path=agent, half_length=agent_half, half_width=0.1)],
    )
    t = np.array([0.0, 1.0])
    series = {"ego_state": (t, np.column_stack([ego_state, ego_state]))}
    result = SimpleNamespace(built=built, outcome=SimpleNamespace(pole_camera_found_s=0.0), series=series)
    out = stopping_feasible(result)
    assert out["room_at_first_observation_m"] == pytest.approx(5.0 - agent_half - half_len)
    assert out["stopping_need_m"] == pytest.approx(stopping_distance(v, dyn, 0.85))
    assert out["feasible"] is True
