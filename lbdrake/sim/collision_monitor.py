"""Contact and gap monitoring between the rover and everything else (SceneGraph proximity)."""

from __future__ import annotations

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.framework import LeafSystem

# The ``contact`` output: in contact (0/1), which other (index into ``others``, -1 for none), and
# the relative horizontal speed at contact (m/s).
Contact = namedview("Contact", ["in_contact", "other", "relative_speed_mps"])


class CollisionMonitor(LeafSystem):
    """Inputs: ``query``, ``body_spatial_velocities``.

    Outputs: ``contact`` (``Contact``) and ``gaps``: the signed distance (m) from the rover to each of ``others``.

    ``ego_geometries`` are the rover's collision geometries; ``others`` is a list of
    (name, geometry ids, body index or None for static, is_agent)."""

    def __init__(self, ego_geometries, ego_body_index: int, others, name: str = "collision_monitor"):
        super().__init__()
        self.set_name(name)
        self._ego = list(ego_geometries)
        self._ego_body = ego_body_index
        self._others = others
        self._owner = {}
        for k, (_, gids, _, _) in enumerate(others):
            for g in gids:
                self._owner[g] = k
        self._ego_set = set(self._ego)
        self._query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        self._velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()])
        )
        self.DeclareVectorOutputPort("contact", len(Contact.get_fields()), self._calc_contact)
        self.DeclareVectorOutputPort("gaps", len(others), self._calc_gaps)

    @property
    def other_names(self) -> list[str]:
        return [o[0] for o in self._others]

    @property
    def agent_slots(self) -> list[int]:
        return [k for k, o in enumerate(self._others) if o[3]]

    def _calc_contact(self, context, output):
        query = self._query.Eval(context)
        for pair in query.ComputePointPairPenetration():
            a, b = pair.id_A, pair.id_B
            other = b if a in self._ego_set else a if b in self._ego_set else None
            if other is None or other not in self._owner:
                continue
            k = self._owner[other]
            velocities = self._velocities.Eval(context)
            v_ego = velocities[self._ego_body].translational()
            body = self._others[k][2]
            v_other = velocities[body].translational() if body is not None else np.zeros(3)
            output.SetFromVector(Contact(np.array([1.0, k, float(np.linalg.norm(v_ego[:2] - v_other[:2]))]))[:])
            return
        output.SetFromVector(Contact(np.array([0.0, -1.0, 0.0]))[:])

    def _calc_gaps(self, context, output):
        query = self._query.Eval(context)
        gaps = [
            min(query.ComputeSignedDistancePairClosestPoints(e, g).distance for g in gids for e in self._ego)
            for _, gids, _, _ in self._others
        ]
        output.SetFromVector(gaps)
