"""When each perception channel first reported each agent (metrics only: it reads ground truth).

Seed 003 table 2 reports an "obstacle found" event per trial; with sensor perception that is
the first obstacle from a channel (the rover's lidar + stereo, or the pole camera over V2I) whose
footprint lies on the agent's true position."""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lbdrake.messages import ObstacleList


class DetectionRecorder(LeafSystem):
    """Inputs ``obstacles_<channel>`` (ObstacleList) per channel and ``body_poses`` (the plant's).

    Discrete state and output ``first_found_s``: channel-major [channel][agent] first simulation
    time a reported obstacle lay within ``match_radius_m`` of the agent's footprint, and nearer to
    the agent than to the rover (so that a rover self-detection is not credited); inf if never."""

    def __init__(self, channels: list[str], agent_bodies: list[tuple[int, float]], ego_body: int,
                 rate_hz: float, match_radius_m: float = 0.5, max_agent_speed_mps: float = 4.5, name: str = "detection_recorder"):
        super().__init__()
        self.set_name(name)
        self._channels = list(channels)
        self._agents = list(agent_bodies)        # (body index, footprint radius)
        self._ego_body = ego_body
        self._match = match_radius_m
        self._max_agent_speed = max_agent_speed_mps
        self._inputs = [self.DeclareAbstractInputPort(f"obstacles_{c}", AbstractValue.Make(ObstacleList()))
                        for c in self._channels]
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        n = max(1, len(self._channels) * len(self._agents))
        self._xd = self.DeclareDiscreteState(np.full(n, np.inf))
        self.DeclareVectorOutputPort("first_found_s", n, self._calc, prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)

    @property
    def channels(self) -> list[str]:
        return list(self._channels)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value().copy()
        t = context.get_time()
        poses = self._poses.Eval(context)
        p_ego = poses[self._ego_body].translation()[:2]
        for c, port in enumerate(self._inputs):
            obstacles = [o for o in port.Eval(context) if not o.static]
            for a, (body, radius) in enumerate(self._agents):
                k = c * len(self._agents) + a
                if math.isfinite(x[k]):
                    continue
                p_agent = poses[body].translation()[:2]
                for o in obstacles:
                    # Where the obstacle is now: predicted from its capture time, or, with no
                    # velocity yet, as old as it is at an RC car's pace.
                    p = o.predicted_center(t) if o.velocity_known else np.asarray(o.p_W)
                    slack = 0.0 if o.velocity_known else self._max_agent_speed * max(t - o.stamp, 0.0)
                    d_agent = float(np.linalg.norm(p - p_agent))
                    if d_agent <= radius + self._match + slack and d_agent < float(np.linalg.norm(p - p_ego)):
                        x[k] = t
                        break
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    def _calc(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value())

    def first_found(self, context) -> dict:
        """{channel: {agent slot: time}} from this system's context."""
        x = context.get_discrete_state(self._xd).get_value()
        n = len(self._agents)
        return {c: [float(x[i * n + a]) for a in range(n)] for i, c in enumerate(self._channels)}
