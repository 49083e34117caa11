"""A stereo rig in front of a textured plane: SceneGraph + the two cameras + StereoDepth."""

import numpy as np
from pydrake.geometry import (
    Box,
    GeometryFrame,
    GeometryInstance,
    PerceptionProperties,
    Rgba,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from lbdrake.paths import MODELS_DIR
from lbdrake.sensors.stereo_camera import add_stereo_rig


def stereo_rig(config, shapes, seed=0):
    """shapes: (name, Shape, X_WG, texture name or None). The rig body sits at the world origin
    (x forward). Returns (diagram, context, stereo)."""
    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    src = sg.RegisterSource("rig")
    for name, shape, X, texture in shapes:
        gid = sg.RegisterAnchoredGeometry(src, GeometryInstance(X, shape, name))
        props = PerceptionProperties()
        props.AddProperty("phong", "diffuse", Rgba(0.9, 0.9, 0.9, 1.0))
        if texture:
            props.AddProperty("phong", "diffuse_map", str(MODELS_DIR / "textures" / f"{texture}.png"))
        props.AddProperty("label", "id", __import__("pydrake.geometry", fromlist=["RenderLabel"]).RenderLabel(1))
        sg.AssignRole(src, gid, props)
    body = sg.RegisterFrame(src, GeometryFrame("rig_body"))
    from pydrake.common.value import AbstractValue
    from pydrake.geometry import FramePoseVector
    from pydrake.systems.primitives import ConstantValueSource

    poses = FramePoseVector()
    poses.set_value(body, RigidTransform())
    src_sys = builder.AddSystem(ConstantValueSource(AbstractValue.Make(poses)))
    builder.Connect(src_sys.get_output_port(), sg.get_source_pose_port(src))
    left, right, stereo = add_stereo_rig(builder, sg, config, body, seed)
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    return diagram, ctx, stereo


def depth_errors(config, distance, seed=0, slant_deg=35.0):
    """Depth errors (measured minus analytic, along each pixel's ray) of the valid pixels that
    see a textured plane crossing the left optical axis at `distance`, turned by slant_deg about
    the vertical so that its disparity varies across the image."""
    from pydrake.math import RotationMatrix

    th = np.radians(slant_deg)
    X_BC = config.X_BC_left()
    centre_B = X_BC @ np.array([0.0, 0.0, distance])
    n_B = np.array([np.cos(th), np.sin(th), 0.0])  # plane normal, body frame
    X_WG = RigidTransform(RotationMatrix.MakeZRotation(th), centre_B + 0.05 * n_B)
    # The plane grows with the distance, so its texture has the same detail in the image.
    shapes = [("wall", Box(0.1, 3.0 * distance, 2.0 * distance), X_WG, "concrete")]
    diagram, ctx, stereo = stereo_rig(config, shapes, seed)
    sctx = stereo.GetMyMutableContextFromRoot(ctx)
    stereo.ExecuteForcedEvents(sctx)
    pts = stereo.GetOutputPort("points").Eval(sctx)
    # Plane in the camera frame: n_C . p = n_C . c_C.
    R_CB = X_BC.rotation().inverse()
    n_C = R_CB @ n_B
    c_C = X_BC.inverse() @ centre_B
    p = pts.xyz.astype(float)
    ray = p / p[:, 2:3]  # z = 1 along each ray
    z_true = (n_C @ c_C) / (ray @ n_C)
    return p[:, 2] - z_true, z_true, pts, stereo
