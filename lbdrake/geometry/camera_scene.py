"""What the cameras draw, in a SceneGraph of their own.

SceneGraph moves every renderer's copy of every geometry on a non-world frame whenever the
plant's state changes, and a body welded to the world has a frame of its own (drake#8943,
#24888). With VTK that was ~0.2-0.4 ms a plant step for the blind-corner world's 43 static
links, paid after every step whether or not a camera rendered. ``CameraScene`` copies every
perception geometry into a second SceneGraph, the static ones anchored (posed once, as the main
scene graph poses them) and the moving ones on frames posed from the plant's body poses. The
cameras render from it, and its poses are brought up to date only when a camera renders.

The main scene graph keeps every geometry and role: contact, ray casting, the prior map and
Meshcat read it as before. The copies have the same shapes, world poses and perception
properties (a test), so the images are the same except where two surfaces tie in depth (the
pole camera's grid lying on the floor): there the renderer's draw order decides, which follows
the scene graph's own order of its geometries (the same from run to run and from process to
process, whatever ids they got)."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    GeometrySet,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderEngineVtkParams,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import LeafSystem

# The VTK renderer every lbdrake camera names.
RENDERER = "lbdrake_vtk"


class CameraScenePoses(LeafSystem):
    """Input ``body_poses`` (the plant's); output ``geometry_pose``, the FramePoseVector of the
    camera scene's moving frames, each at its body's pose."""

    def __init__(self, frames: list[tuple[object, int]], name: str = "camera_scene_poses"):
        super().__init__()
        self.set_name(name)
        self._frames = list(frames)  # (camera scene FrameId, plant body index)
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractOutputPort("geometry_pose", lambda: AbstractValue.Make(FramePoseVector()), self._calc)

    def _calc(self, context, output):
        poses = self._poses.Eval(context)
        frames = output.get_mutable_value()
        frames.clear()
        for fid, body in self._frames:
            frames.set_value(fid, poses[body])


class CameraScene:
    """The cameras' SceneGraph (``scene_graph``, with lbdrake's VTK renderer) beside the plant's;
    ``frame_id`` maps a frame of the plant's scene graph to its copy here, ``copies`` each
    perception geometry to its copy. Build it once the plant is finalized and every
    geometry is registered (geometry added to the main scene graph later is not copied)."""

    def __init__(self, builder, plant, scene_graph, static_poses: dict, name: str = "camera_scene"):
        inspector = scene_graph.model_inspector()
        world = inspector.world_frame_id()
        self.scene_graph = builder.AddSystem(SceneGraph())
        self.scene_graph.set_name(name)
        source = self.scene_graph.RegisterSource("plant_geometry")
        # Every frame that moves gets a copy (a camera may ride on one with nothing drawn on it).
        self._frames = {world: self.scene_graph.world_frame_id()}
        self.copies = {}  # main GeometryId -> its copy here
        moving = []  # (copy, plant body index)
        for i in range(plant.num_bodies()):
            fid = plant.GetBodyFrameIdIfExists(BodyIndex(i))
            if fid is not None and fid != world and fid not in static_poses:
                self._frames[fid] = self.scene_graph.RegisterFrame(source, GeometryFrame(inspector.GetName(fid)))
                moving.append((self._frames[fid], i))
        for gid in sorted(
            inspector.GetGeometryIds(GeometrySet(inspector.GetAllGeometryIds()), Role.kPerception),
            key=lambda g: g.get_value(),
        ):
            frame = inspector.GetFrameId(gid)
            name_G = f"{inspector.GetName(frame)}/{inspector.GetName(gid)}"
            props = PerceptionProperties(inspector.GetPerceptionProperties(gid))
            if frame == world or frame in static_poses:
                # Posed as the main scene graph poses it: X_WF (the welded body) times X_FG.
                X_WF = static_poses.get(frame, RigidTransform())
                instance = GeometryInstance(X_WF @ inspector.GetPoseInFrame(gid), inspector.GetShape(gid), name_G)
                copy = self.scene_graph.RegisterAnchoredGeometry(source, instance)
            else:
                instance = GeometryInstance(inspector.GetPoseInFrame(gid), inspector.GetShape(gid), name_G)
                copy = self.scene_graph.RegisterGeometry(source, self._frames[frame], instance)
            self.scene_graph.AssignRole(source, copy, props)
            self.copies[gid] = copy
        # The renderer once the geometry is in, as the plant's scene graph had it: VTK given the
        # anchored geometry one by one drew its first image unlike the later ones (a calibration's
        # empty scene would not match its kept renders).
        self.scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))
        self.poses = builder.AddSystem(CameraScenePoses(moving, name=f"{name}_poses"))
        builder.Connect(plant.get_body_poses_output_port(), self.poses.GetInputPort("body_poses"))
        builder.Connect(self.poses.GetOutputPort("geometry_pose"), self.scene_graph.get_source_pose_port(source))

    def frame_id(self, main_frame_id):
        """The camera scene's copy of a frame of the plant's scene graph (the world is the world)."""
        try:
            return self._frames[main_frame_id]
        except KeyError:
            raise KeyError(
                f"frame {main_frame_id} is not a moving body's frame: a camera on a static body "
                "goes on the world frame at that body's pose"
            ) from None
