"""When each perception channel first reported each agent (metrics only: it reads ground truth).

Seed 003 table 2 reports an "obstacle found" event per trial; with sensor perception that is
the first obstacle from a channel (the rover's lidar + stereo, or the pole camera over V2I) that
lay on the agent when it was measured: its position is compared with where the agent truly was
at the report's capture time (its stamp), from a log of the true poses this system keeps. No
allowance for how far the agent might have driven since: a report of a wall fragment the agent
passes is not the agent."""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lbdrake.messages import ObstacleList

# A report's position uncertainty enters as this many of its 1-sigma (95 % in one axis).
POSITION_SIGMAS = 2.0


class DetectionRecorder(LeafSystem):
    """Inputs ``obstacles_<channel>`` (ObstacleList) per channel and ``body_poses`` (the plant's).

    Discrete state and output ``first_found_s``: channel-major [channel][agent] first simulation
    time a moving obstacle was reported whose position, at its capture time, lay within the
    agent's footprint radius + ``POSITION_SIGMAS`` x its position sigma + ``match_radius_m`` of
    where the agent was then, and nearer to the agent than to the rover (so that a rover
    self-detection is not credited); inf if never. Static (structure) reports never count.

    A second discrete state holds the true ground positions of the rover and the agents at the
    last ``history_s`` of update times; a report captured before the oldest of them cannot be
    placed and is not credited."""

    def __init__(
        self,
        channels: list[str],
        agent_bodies: list[tuple[int, float]],
        ego_body: int,
        rate_hz: float,
        match_radius_m: float = 0.5,
        history_s: float = 5.0,
        name: str = "detection_recorder",
    ):
        super().__init__()
        self.set_name(name)
        self._channels = list(channels)
        self._agents = list(agent_bodies)  # (body index, footprint radius)
        self._ego_body = ego_body
        self._match = match_radius_m
        self._inputs = [
            self.DeclareAbstractInputPort(f"obstacles_{c}", AbstractValue.Make(ObstacleList())) for c in self._channels
        ]
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        n = max(1, len(self._channels) * len(self._agents))
        self._xd = self.DeclareDiscreteState(np.full(n, np.inf))
        # Pose log, one row per update: [t, x_ego, y_ego, x_agent0, y_agent0, ...]; unused rows t = nan.
        self._rows = int(math.ceil(history_s * rate_hz)) + 1
        self._width = 3 + 2 * len(self._agents)
        self._log = self.DeclareDiscreteState(np.full(self._rows * self._width, np.nan))
        self.DeclareVectorOutputPort("first_found_s", n, self._calc, prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)

    @property
    def channels(self) -> list[str]:
        return list(self._channels)

    def _logged(self, context, t: float, poses) -> np.ndarray:
        """The pose log with the current true positions written over its oldest row, sorted by time."""
        log = context.get_discrete_state(self._log).get_value().reshape(self._rows, self._width).copy()
        bodies = [self._ego_body] + [body for body, _ in self._agents]
        row = [t] + [c for b in bodies for c in poses[b].translation()[:2]]
        times = np.where(np.isnan(log[:, 0]), -np.inf, log[:, 0])  # unused rows first to go
        same = np.flatnonzero(times == t)
        log[same[0] if len(same) else int(np.argmin(times))] = row
        return log[np.argsort(np.where(np.isnan(log[:, 0]), np.inf, log[:, 0]))]

    @staticmethod
    def _positions_at(log: np.ndarray, stamp: float) -> np.ndarray | None:
        """(1 + agents, 2) true ground positions at ``stamp``, linear between logged updates;
        None before the oldest one."""
        rows = log[~np.isnan(log[:, 0])]
        if stamp < rows[0, 0] - 1e-9:
            return None
        stamp = min(stamp, rows[-1, 0])
        return np.array([np.interp(stamp, rows[:, 0], rows[:, k]) for k in range(1, rows.shape[1])]).reshape(-1, 2)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value().copy()
        log = self._logged(context, context.get_time(), self._poses.Eval(context))
        for c, port in enumerate(self._inputs):
            for o in port.Eval(context):
                if o.static:
                    continue  # structure (walls) is never an agent
                at_stamp = self._positions_at(log, o.stamp)
                if at_stamp is None:
                    continue
                p = np.asarray(o.p_W, float)
                d_ego = float(np.linalg.norm(p - at_stamp[0]))
                for a, (_, radius) in enumerate(self._agents):
                    k = c * len(self._agents) + a
                    d_agent = float(np.linalg.norm(p - at_stamp[1 + a]))
                    reach = radius + POSITION_SIGMAS * o.position_sigma + self._match
                    if math.isinf(x[k]) and d_agent <= reach and d_agent < d_ego:
                        x[k] = context.get_time()
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)
        discrete_state.get_mutable_vector(self._log).SetFromVector(log.ravel())

    def _calc(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value())

    def first_found(self, context) -> dict:
        """{channel: {agent slot: time}} from this system's context."""
        x = context.get_discrete_state(self._xd).get_value()
        n = len(self._agents)
        return {c: [float(x[i * n + a]) for a in range(n)] for i, c in enumerate(self._channels)}
