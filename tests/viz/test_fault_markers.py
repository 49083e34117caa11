"""The fault timeline in Meshcat (lbdrake/viz/meshcat_scene.py ``FaultVisualizer``): a marker
per fault, named after it, shown exactly while the fault lasts, over the rover for its own
producers and on the pole for the pole camera and the link."""

import msgpack
import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams

from lbdrake.faults.timeline import FaultConfig
from lbdrake.viz.meshcat_scene import FaultVisualizer

POLE = [3.5, -1.0, 3.0]


def _visible(meshcat, path) -> bool:
    return bool(msgpack.unpackb(meshcat._GetPackedProperty(path, "visible"))["value"])


def _position(meshcat, path) -> np.ndarray:
    """The translation of the path's transform (Meshcat packs the 4 x 4 matrix column-major)."""
    matrix = msgpack.unpackb(meshcat._GetPackedTransform(path))["matrix"]
    return np.asarray(matrix, float).reshape(4, 4).T[:3, 3]


def test_each_fault_has_a_named_marker_shown_only_inside_its_window():
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    faults = [
        FaultConfig(target="lidar", kind="blackout", start_s=1.0, end_s=2.0),
        FaultConfig(target="v2i", kind="outage", start_s=1.5),
    ]
    viz = FaultVisualizer(meshcat, 0.1, faults, camera_position=POLE)
    ctx = viz.CreateDefaultContext()
    viz.GetInputPort("ego_state").FixValue(ctx, [4.0, -2.0, 0.0, 1.0, 0.0, 0.0])
    lidar, link = "/faults/0_lidar_blackout", "/faults/1_v2i_outage"
    seen = {}
    for t in (0.5, 1.0, 1.7, 2.0, 5.0):
        ctx.SetTime(t)
        viz.ForcedPublish(ctx)
        seen[t] = (_visible(meshcat, lidar), _visible(meshcat, link))
    # [start, end): the lidar's from 1.0 up to 2.0; the link's from 1.5 to the end of the run.
    assert seen == {0.5: (False, False), 1.0: (True, False), 1.7: (True, True), 2.0: (False, True), 5.0: (False, True)}
    # Over the rover (x, y from its state), the second fault one step higher and on the pole.
    assert np.allclose(_position(meshcat, lidar), [4.0, -2.0, 1.1])
    assert np.allclose(_position(meshcat, link), np.add(POLE, [0.0, 0.0, 0.25 + 0.18]))
