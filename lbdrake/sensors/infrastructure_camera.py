"""The pole camera of seed 003 §2.4-2.6: a world-fixed colour camera rendered by SceneGraph
(RenderEngineVtk), 2.5 m up, 640 x 480 at 30 fps, looking at the junction. Its images go to the
``CameraDetector`` (perception) and from there over the V2I link to the rover. Its calibration
(background, grid homography, MLR) is perception's: ``perception/camera_calibration.py``."""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    MakeRenderEngineVtk,
    QueryObject,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageRgba8U

from lbdrake.errors import ScenarioError
from lbdrake.geometry.bodies import moving_bodies, visual_box
from lbdrake.geometry.camera import camera_rotation, in_camera, pixels, project
from lbdrake.sensors.stereo_camera import RENDERER

# Seed 003 §2.5: a 3 x 3 m grid of 7 x 7 points on the floor of the junction, as
# models/blind_corner.sdf draws it (x 0..3, y -1.5..1.5): the defaults of PoleCameraConfig's grid.
GRID_ORIGIN = (0.0, -1.5)
GRID_SIZE_M = 3.0
GRID_POINTS = 7


# Memory per pixel of one pole-camera frame: the rendered RGBA and depth images (8 bytes), the
# detector's bank of 8 int16 RGB noise frames (48) and its colour images and masks (~8).
BYTES_PER_PIXEL = 64
MAX_FRAME_MIB = 512
MAX_RATE_HZ = 120.0


# How the pole camera renders: "full" renders every image whole; "changed_region" renders only
# the part of the image where a moving body can be and pastes it into the image of the scene
# without them (the calibration's), for fast sensor mode (README, performance).
RENDER_MODES = ("full", "changed_region")
# Pixels added around a moving body's projected box (its antialiased edge, rounding), and the
# box's own padding (surface samples lie a hair inside a curved surface).
REGION_MARGIN_PX = 4
MOVER_PAD_M = 0.01


# (No ``from __future__ import annotations`` in this module: Drake's YAML loader reads the field
# types of the config below as written.)
# More calibration grid points per side than any ground grid is drawn with (its lines are 1 cm).
MAX_GRID_POINTS = 1000


@dc.dataclass
class PoleCameraConfig:
    """The pole camera of seed 003 §2.4-2.6 / §3.2 (2.5 m high, 640 x 480, 30 fps, 90° FOV): the
    sensor alone. With its detector it is perception's ``InfrastructureCameraConfig``."""

    # On a 0.2 m bracket off the pole (pole axis at x 5.6, y -4.8), so rays clear the pole.
    position: list[float] = dc.field(default_factory=lambda: [5.45, -4.65, 2.5])
    look_at: list[float] = dc.field(default_factory=lambda: [0.8, 2.0, 0.0])
    hfov_deg: float = 90.0
    width: int = 640
    height: int = 480
    rate_hz: float = 30.0
    max_range_m: float = 30.0
    # Image brightness relative to normal light (seed 003 table 8 case 5: low light).
    brightness: float = 1.0
    # Read noise of the image (1 sigma, grey levels of 255).
    noise_sigma: float = 2.0
    # The ground grid the camera is calibrated on (seed 003 §2.5): its corner with the smallest
    # x and y, its side and its points per side. It must match the grid the world draws (a
    # generated junction sets it); the defaults are models/blind_corner.sdf's.
    grid_origin: list[float] = dc.field(default_factory=lambda: list(GRID_ORIGIN))
    grid_size_m: float = GRID_SIZE_M
    grid_points: int = GRID_POINTS
    # "full", or "changed_region" (fast mode: RENDER_MODES).
    render: str = "full"

    def validate(self, prefix: str = "infrastructure_camera") -> None:
        """Checks the camera's own values; whether it sees the junction is ``check_sees_junction``."""
        if len(self.position) != 3 or len(self.look_at) != 3:
            raise ScenarioError(f"field '{prefix}': position and look_at need [x, y, z]")
        if not 0 < self.hfov_deg < 180:
            raise ScenarioError(f"field '{prefix}.hfov_deg': must be in (0, 180), got {self.hfov_deg}")
        for name in ("width", "height", "rate_hz", "max_range_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0, got {v!r}")
        mib = self.width * self.height * BYTES_PER_PIXEL / 2**20
        if mib > MAX_FRAME_MIB:
            raise ScenarioError(
                f"field '{prefix}.width': {self.width} x {self.height} px would take ~{mib:.0f} MiB per "
                f"frame ({BYTES_PER_PIXEL} bytes per pixel), beyond {MAX_FRAME_MIB} MiB"
            )
        if self.rate_hz > MAX_RATE_HZ:
            raise ScenarioError(f"field '{prefix}.rate_hz': must be in (0, {MAX_RATE_HZ:g}] fps, got {self.rate_hz}")
        if math.dist(self.position, self.look_at) < 1e-6:
            raise ScenarioError(f"field '{prefix}.look_at': equals the camera position")
        if not 0 < self.brightness <= 2:
            raise ScenarioError(f"field '{prefix}.brightness': in (0, 2], got {self.brightness}")
        if not (math.isfinite(self.noise_sigma) and self.noise_sigma >= 0):
            raise ScenarioError(f"field '{prefix}.noise_sigma': must be >= 0, got {self.noise_sigma!r}")
        if len(self.grid_origin) != 2 or not all(map(math.isfinite, self.grid_origin)):
            raise ScenarioError(f"field '{prefix}.grid_origin': expected [x, y]")
        if not (math.isfinite(self.grid_size_m) and self.grid_size_m > 0):
            raise ScenarioError(f"field '{prefix}.grid_size_m': must be > 0, got {self.grid_size_m!r}")
        if self.render not in RENDER_MODES:
            raise ScenarioError(f"field '{prefix}.render': one of {', '.join(RENDER_MODES)}, got {self.render!r}")
        if not 3 <= self.grid_points <= MAX_GRID_POINTS:
            # At least 3 per side for a homography; the calibration fits every grid point's
            # pixel, so an unbounded count is unbounded memory (10**6 per side: 10**12 points).
            raise ScenarioError(
                f"field '{prefix}.grid_points': in [3, {MAX_GRID_POINTS}] per side, got {self.grid_points}"
            )

    def grid_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """The grid's x and y lines."""
        steps = np.linspace(0.0, self.grid_size_m, self.grid_points)
        return self.grid_origin[0] + steps, self.grid_origin[1] + steps


def intrinsics(cfg) -> tuple[float, float, float, float]:
    fx = cfg.width / 2.0 / math.tan(math.radians(cfg.hfov_deg) / 2.0)
    return fx, fx, cfg.width / 2.0, cfg.height / 2.0


def camera_pose(cfg) -> RigidTransform:
    """X_WC of the pole camera (C: x right, y down, z forward)."""
    return RigidTransform(camera_rotation(cfg.position, cfg.look_at), np.asarray(cfg.position, float))


class PoleCamera(LeafSystem):
    """A world-fixed colour camera. Input ``geometry_query``; output ``color_image``
    (ImageRgba8U, what Drake's RgbdSensor renders). With ``render: changed_region`` and an image
    of the scene without its movers set (``set_background``), only the region where a mover's
    visual box projects (and the principal point, which a pinhole crop must contain) is
    rendered, as a camera with the same focal length and a shifted principal point: the same
    rays, fewer pixels. Where no mover is in view, nothing is rendered."""

    def __init__(self, cfg, world_frame_id, movers=(), name: str = "pole_camera"):
        """``movers``: (FrameId, (8, 3) corners of the body's visual box in that frame), per
        body that moves."""
        super().__init__()
        self.set_name(name)
        self._cfg = cfg
        self._world = world_frame_id
        self._movers = [(fid, np.asarray(c, float)) for fid, c in movers]
        self._intrinsics = intrinsics(cfg)
        self._X_WC = camera_pose(cfg)
        self._camera = self._render_camera(0, 0, cfg.width, cfg.height)
        self._background = None
        self._query = self.DeclareAbstractInputPort("geometry_query", AbstractValue.Make(QueryObject()))
        self.DeclareAbstractOutputPort(
            "color_image",
            lambda: AbstractValue.Make(ImageRgba8U(cfg.width, cfg.height)),
            self._calc,
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )

    def query_object_input_port(self):
        return self._query

    def color_image_output_port(self):
        return self.GetOutputPort("color_image")

    def set_background(self, rgba: np.ndarray | None) -> None:
        """The image of the scene without its movers (None: render every image whole). Set
        before simulating, like a calibration."""
        if rgba is not None and self._cfg.render == "changed_region":
            self._background = np.array(rgba, np.uint8).reshape(self._cfg.height, self._cfg.width, 4)
        else:
            self._background = None

    def _render_camera(self, u0: int, v0: int, w: int, h: int) -> ColorRenderCamera:
        fx, fy, cx, cy = self._intrinsics
        info = CameraInfo(w, h, fx, fy, cx - u0, cy - v0)
        return ColorRenderCamera(RenderCameraCore(RENDERER, info, ClippingRange(0.05, 100.0), RigidTransform()), False)

    def changed_region(self, query) -> tuple[int, int, int, int] | None:
        """(u0, v0, u1, v1) of the pixels a mover can cover, with the principal point; None when
        no mover is in view."""
        fx, fy, cx, cy = self._intrinsics
        W, H = self._cfg.width, self._cfg.height
        boxes = []
        for fid, corners_F in self._movers:
            p_C = in_camera(query.GetPoseInWorld(fid).multiply(corners_F.T).T, self._X_WC)
            if (p_C[:, 2] <= 0.05).all():
                continue  # behind the camera
            if (p_C[:, 2] <= 0.05).any():
                return 0, 0, W, H  # straddles the image plane
            u, v = pixels(p_C, fx, fy, cx, cy).T
            box = (
                math.floor(u.min()) - REGION_MARGIN_PX,
                math.floor(v.min()) - REGION_MARGIN_PX,
                math.ceil(u.max()) + REGION_MARGIN_PX,
                math.ceil(v.max()) + REGION_MARGIN_PX,
            )
            if box[2] > 0 and box[3] > 0 and box[0] < W and box[1] < H:
                boxes.append(box)
        if not boxes:
            return None
        c0, c1 = math.floor(cx) - 1, math.floor(cy) - 1  # the principal point strictly inside
        return (
            max(0, min(min(b[0] for b in boxes), c0)),
            max(0, min(min(b[1] for b in boxes), c1)),
            min(W, max(max(b[2] for b in boxes), c0 + 3)),
            min(H, max(max(b[3] for b in boxes), c1 + 3)),
        )

    def _calc(self, context, output) -> None:
        query = self._query.Eval(context)
        image = output.get_mutable_value()
        if self._background is None:
            image.mutable_data[:] = query.RenderColorImage(self._camera, self._world, self._X_WC).data
            return
        image.mutable_data[:] = self._background
        region = self.changed_region(query)
        if region is None:
            return
        u0, v0, u1, v1 = region
        crop = query.RenderColorImage(self._render_camera(u0, v0, u1 - u0, v1 - v0), self._world, self._X_WC)
        image.mutable_data[v0:v1, u0:u1] = crop.data


def add_infrastructure_camera(builder, scene_graph, cfg, movers=(), name: str = "pole_camera") -> PoleCamera:
    """The pole camera, on ``scene_graph``'s renderer; ``movers`` as PoleCamera takes them."""
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))
    camera = builder.AddSystem(PoleCamera(cfg, scene_graph.world_frame_id(), movers, name))
    builder.Connect(scene_graph.get_query_output_port(), camera.query_object_input_port())
    return camera


def mover_boxes(plant, scene_graph) -> list:
    """PoleCamera's ``movers``: (FrameId, corners of its visual box) of every drawn body that
    is not welded to the world."""
    out = []
    for body in moving_bodies(plant):
        box = visual_box(plant, scene_graph, body)
        if box is None:
            continue
        lo, hi = box[0] - MOVER_PAD_M, box[1] + MOVER_PAD_M
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        out.append((plant.GetBodyFrameIdOrThrow(body.index()), corners))
    return out


def check_sees_junction(cfg) -> None:
    """The calibration grid must be in front of the camera and inside its image."""
    X_WC = camera_pose(cfg)
    xs, ys = cfg.grid_xy()
    g = np.array([(x, y, 0.0) for x in xs for y in ys])
    depth = (g - X_WC.translation()) @ X_WC.rotation().matrix()[:, 2]
    uv = project(g, X_WC, *intrinsics(cfg))
    inside = (depth > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < cfg.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cfg.height)
    if not inside.all():
        raise ScenarioError(
            f"field 'infrastructure_camera': the camera at {list(cfg.position)} looking at {list(cfg.look_at)} "
            f"does not see the junction: {int((~inside).sum())} of {len(g)} calibration grid points "
            f"(x {xs[0]:.2f}..{xs[-1]:.2f}, y {ys[0]:.2f}..{ys[-1]:.2f} m) fall outside its image"
        )
