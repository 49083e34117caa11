"""Joins the obstacle lists of several perception sources into the one the controller reads."""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lbdrake.messages import ObstacleList


class ObstacleMerger(LeafSystem):
    """Inputs ``obstacles_<channel>`` (ObstacleList) per channel name; output ``obstacles``."""

    def __init__(self, sources: list[str], name: str = "obstacle_merger"):
        super().__init__()
        self.set_name(name)
        self._inputs = [
            self.DeclareAbstractInputPort(f"obstacles_{s}", AbstractValue.Make(ObstacleList())) for s in sources
        ]
        self.DeclareAbstractOutputPort("obstacles", lambda: AbstractValue.Make(ObstacleList()), self._calc)

    def _calc(self, context, output):
        merged = []
        for port in self._inputs:
            merged.extend(port.Eval(context))
        output.set_value(ObstacleList(tuple(merged)))
