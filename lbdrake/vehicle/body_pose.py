"""Ground-truth pose of one body of the plant as a vector, for metrics, logs and display (a
selector on the plant's body_poses port; it estimates nothing and never feeds the controller)."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem


class BodyPose(LeafSystem):
    """Input ``body_poses`` (the plant's); output ``pose`` [x, y, z, roll, pitch, yaw]."""

    def __init__(self, body_index: int, name: str = "truth_pose"):
        super().__init__()
        self.set_name(name)
        self._body = int(body_index)
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort("pose", 6, self._calc)

    def _calc(self, context, output):
        X = self._poses.Eval(context)[self._body]
        output.SetFromVector(np.concatenate([X.translation(), RollPitchYaw(X.rotation()).vector()]))


class BodyPose7(LeafSystem):
    """Input ``body_poses``; output ``pose`` [x, y, z, qw, qx, qy, qz] (display only)."""

    def __init__(self, body_index: int, name: str = "truth_pose7"):
        super().__init__()
        self.set_name(name)
        self._body = int(body_index)
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort("pose", 7, self._calc)

    def _calc(self, context, output):
        X = self._poses.Eval(context)[self._body]
        output.SetFromVector(np.concatenate([X.translation(), X.rotation().ToQuaternion().wxyz()]))
