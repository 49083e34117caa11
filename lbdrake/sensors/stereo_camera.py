"""A binocular (stereo) camera: two rendered Drake cameras, OpenCV SGBM, depth Z = f B / d.

Seed 000 §2.3 (its eq. 1) takes depth from disparity, Z = f T / d. ``add_stereo_camera`` puts two
``RgbdSensor`` cameras (RenderEngineVtk) on a body, parallel optical axes a baseline B apart (so the
pair is rectified by construction), and a ``StereoDepth`` system that, at the camera rate, runs
``cv2.StereoSGBM`` on the pair (``mode: full``) or — for sweeps — turns the left camera's rendered
depth at the output pixels (a depth render of those pixels only) into a disparity with sub-pixel
noise sigma_d and OpenCV's 1/16 px quantisation (``mode: fast``), so the depth error grows as
Z^2 sigma_d / (f B) in both modes. Invalid pixels
(no match, too little texture, out of range, sky) are dropped; the texture model of the fast mode
is that every rendered surface is textured (lbdrake's models are) and the sky is not. Output: a point set in the left camera frame C
(x right, y down, z forward) in the same ``LidarScan`` layout the lidar uses (intensity = grey
level, ring = 16-pixel row band, range = depth Z), and the disparity image.

Preset D455 (seed 000 §4.2.1, DESIGN): baseline 95 mm, depth FOV about 87 x 58 deg, 0.6-6 m ideal;
640 x 480 by default (non-square pixels keep both FOVs).
"""

import dataclasses as dc
import math

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera, RenderCameraCore
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageRgba8U, RgbdSensor

from lbdrake.errors import ScenarioError
from lbdrake.geometry.camera_scene import RENDERER
from lbdrake.messages import LidarScan
from lbdrake.sensors.lidar import MountConfig

# Camera frame C (x right, y down, z forward) in a body frame B (x forward, y left, z up).
R_BC = RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))


# Memory per pixel of one stereo frame: two rendered RGBA images and depth images (16 bytes),
# the grey images and their noise (10), the disparity (4) and the point rays (~2).
BYTES_PER_PIXEL = 32
MAX_FRAME_MIB = 512
MAX_RATE_HZ = 120.0


@dc.dataclass
class StereoCameraConfig:
    enabled: bool = True
    name: str = "stereo"
    preset: str = "D455"
    # Left camera on the body: the rig's optical centre; the right one is baseline_m to its right.
    mount: MountConfig = dc.field(
        default_factory=lambda: MountConfig(xyz=[0.28, 0.0475, 0.40], rpy_deg=[0.0, 12.0, 0.0])
    )
    baseline_m: float = 0.095
    width: int = 640
    height: int = 480
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    rate_hz: float = 10.0
    mode: str = "full"  # "full" (render both, SGBM) or "fast" (depth + noise)
    min_depth_m: float = 0.5
    max_depth_m: float = 8.0
    # SGBM
    # Multiple of 16. 64 reaches down to f B / 64 = 0.5 m (the D455 is specified from 0.6 m).
    num_disparities: int = 64
    block_size: int = 5  # odd
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    # Image sensor noise added to both rendered images (grey levels, 1 sigma): renders are
    # noise-free, real cameras are not, and SGBM's error depends on it.
    image_noise_std: float = 2.0
    # Disparity noise of the fast mode (px, 1 sigma): what full-mode SGBM gives on lbdrake's
    # textures with the image noise above (0.18-0.24 px over 1-8 m, tests/test_stereo.py).
    disparity_sigma_px: float = 0.22
    fast_dropout: float = 0.0
    # Texture gate: pixels whose mean horizontal gradient over a 7 x 7 window is below this
    # (grey levels per pixel) are invalid; SGBM returns noise on blank sky and flat paint.
    min_texture: float = 3.0
    # Output every point_stride-th pixel in each direction.
    point_stride: int = 4

    def validate(self, prefix: str) -> None:
        if self.preset != "D455":
            raise ScenarioError(f"field '{prefix}.preset': unknown stereo preset '{self.preset}' (D455)")
        if not self.baseline_m > 0:
            raise ScenarioError(f"field '{prefix}.baseline_m': must be > 0, got {self.baseline_m}")
        if self.width < 16 or self.height < 16:
            raise ScenarioError(f"field '{prefix}.width': resolution {self.width} x {self.height} is too small")
        mib = self.width * self.height * BYTES_PER_PIXEL / 2**20
        if mib > MAX_FRAME_MIB:
            raise ScenarioError(
                f"field '{prefix}.width': {self.width} x {self.height} px would take ~{mib:.0f} MiB per "
                f"frame ({BYTES_PER_PIXEL} bytes per pixel), beyond {MAX_FRAME_MIB} MiB"
            )
        for name in ("hfov_deg", "vfov_deg"):
            if not 0 < getattr(self, name) < 170:
                raise ScenarioError(f"field '{prefix}.{name}': must be in (0, 170) deg")
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ScenarioError(
                f"field '{prefix}.num_disparities': must be a positive multiple of 16, got {self.num_disparities}"
            )
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ScenarioError(f"field '{prefix}.block_size': must be odd, got {self.block_size}")
        if self.mode not in ("full", "fast"):
            raise ScenarioError(f"field '{prefix}.mode': 'full' or 'fast', got '{self.mode}'")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ScenarioError(f"field '{prefix}.min_depth_m': needs 0 < min_depth_m < max_depth_m")
        if not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ScenarioError(f"field '{prefix}.rate_hz': must be in (0, {MAX_RATE_HZ:g}] fps, got {self.rate_hz}")
        if self.point_stride < 1 or not 0 <= self.fast_dropout < 1:
            raise ScenarioError(f"field '{prefix}': point_stride >= 1, fast_dropout in [0, 1)")
        # Written as `not (v >= 0)`: NaN fails too.
        for name in ("image_noise_std", "disparity_sigma_px", "min_texture"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ScenarioError(f"field '{prefix}.{name}': must be >= 0, got {getattr(self, name)!r}")

    @property
    def fx(self) -> float:
        return 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fy(self) -> float:
        return 0.5 * self.height / math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def cx(self) -> float:
        return 0.5 * (self.width - 1)

    @property
    def cy(self) -> float:
        return 0.5 * (self.height - 1)

    def camera_info(self, stride: int = 1) -> CameraInfo:
        """The renderer's camera of every ``stride``-th pixel each way: its pixel (i, j) renders
        the ray ((s i - cx) / fx, (s j - cy) / fy, 1) that lbdrake unprojects for pixel (s i, s j).
        Drake's renderer puts pixel k's centre at k + 1/2 from the image's edge, lbdrake (as
        OpenCV and ROS) at k: hence the principal point cx / s + 1/2."""
        s = stride
        w, h = -(-self.width // s), -(-self.height // s)
        return CameraInfo(w, h, self.fx / s, self.fy / s, self.cx / s + 0.5, self.cy / s + 0.5)

    def grid_camera_info(self) -> CameraInfo:
        """The renderer's camera of the output pixels only (fast mode's depth; a sixteenth of
        the pixels at stride 4)."""
        return self.camera_info(self.point_stride)

    def X_BC_left(self) -> RigidTransform:
        X_BR = self.mount.transform()  # the rig, x forward
        return RigidTransform(X_BR.rotation() @ R_BC, X_BR.translation())

    def X_BC_right(self) -> RigidTransform:
        X_BR = self.mount.transform()
        return RigidTransform(X_BR.rotation() @ R_BC, X_BR @ np.array([0.0, -self.baseline_m, 0.0]))


def depth_from_disparity(d: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """Z = f B / d (seed 000 eq. 1); d in px (> 0), Z in m; inf where d <= 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d > 0, fx * baseline / d, np.inf)


def sgbm(config: StereoCameraConfig):
    bs = config.block_size
    return cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=config.num_disparities,
        blockSize=bs,
        P1=8 * bs * bs,
        P2=32 * bs * bs,
        disp12MaxDiff=1,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window,
        speckleRange=config.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def grey(rgba: np.ndarray, noise_std: float = 0.0, rng=None) -> np.ndarray:
    g = cv2.cvtColor(np.ascontiguousarray(rgba[:, :, :3]), cv2.COLOR_RGB2GRAY)
    if noise_std > 0:
        g = np.clip(g + rng.standard_normal(g.shape) * noise_std, 0, 255).astype(np.uint8)
    return g


def texture(grey_image: np.ndarray) -> np.ndarray:
    """Mean absolute horizontal gradient over a 7 x 7 window (grey levels per pixel)."""
    g = cv2.Sobel(grey_image, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    return cv2.boxFilter(np.abs(g), -1, (7, 7))


def disparity_full(left_grey: np.ndarray, right_grey: np.ndarray, matcher, min_texture: float = 0.0) -> np.ndarray:
    """SGBM disparity in px (float32); OpenCV's fixed-point 1/16 px undone; <= 0 is invalid,
    and so is every pixel with less texture than ``min_texture``."""
    d = matcher.compute(left_grey, right_grey).astype(np.float32) / 16.0
    if min_texture > 0:
        d[texture(left_grey) < min_texture] = -1.0
    return d


def fast_draws(shape, config: StereoCameraConfig, rng) -> tuple[np.ndarray, np.ndarray | None]:
    """Fast mode's random draws for ``shape`` pixels: the disparity noise N(0, 1) (float32)
    and the dropped pixels (None without dropout)."""
    noise = rng.standard_normal(shape).astype(np.float32)
    return noise, (rng.random(shape) < config.fast_dropout if config.fast_dropout > 0 else None)


def disparity_from_depth(
    depth: np.ndarray, noise: np.ndarray, dropped: np.ndarray | None, config: StereoCameraConfig
) -> np.ndarray:
    """Fast mode's disparity of rendered depths (m) with their draws (``fast_draws`` of the same
    shape): f B / Z + N(0, sigma_d), quantised to 1/16 px, pixel by pixel."""
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(np.isfinite(depth) & (depth > 0), config.fx * config.baseline_m / depth, 0.0)
    d = d + noise * config.disparity_sigma_px
    d = np.round(d * 16.0) / 16.0
    if dropped is not None:
        d[dropped] = 0.0
    d[d >= config.num_disparities] = 0.0  # beyond SGBM's search range: no match either
    return d.astype(np.float32)


class StereoDepth(LeafSystem):
    """Inputs ``left_image``, ``right_image`` (RGBA, full mode), ``left_depth`` (fast mode: the
    left camera's depth at the output pixels, ``grid_camera_info``). Outputs ``points``
    (LidarScan layout, left camera frame, stamp = capture time) and ``disparity`` (float32 px,
    <= 0 invalid; H x W in full mode, the output pixels' ceil(H / s) x ceil(W / s) in fast
    mode), held between frames."""

    def __init__(
        self,
        config: StereoCameraConfig,
        seed: int,
        X_BC: RigidTransform,
        body_frame_id=None,
        name: str = "stereo_depth",
    ):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._seed = int(seed)
        self._X_BC = X_BC
        self._matcher = sgbm(config)
        h, w = config.height, config.width
        self._left = self.DeclareAbstractInputPort("left_image", AbstractValue.Make(ImageRgba8U(w, h)))
        self._right = self.DeclareAbstractInputPort("right_image", AbstractValue.Make(ImageRgba8U(w, h)))
        grid = config.grid_camera_info()
        self._depth = self.DeclareAbstractInputPort(
            "left_depth", AbstractValue.Make(ImageDepth32F(grid.width(), grid.height()))
        )
        # Optional [x, y, z, qw, qx, qy, qz] of the body, only to place the cloud for display.
        self._pose = self.DeclareVectorInputPort("X_WB", 7)
        s = config.point_stride
        v, u = np.mgrid[0:h:s, 0:w:s]
        self._uv = (u.ravel(), v.ravel())
        self._rays = np.stack(
            [(u.ravel() - config.cx) / config.fx, (v.ravel() - config.cy) / config.fy, np.ones(u.size)], axis=1
        ).astype(np.float32)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Frame()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)
        self.DeclareAbstractOutputPort(
            "points",
            lambda: AbstractValue.Make(LidarScan.empty(config.name)),
            lambda c, o: o.set_value(c.get_abstract_state(self._state).get_value().points),
            prerequisites_of_calc={self.xa_ticket()},
        )
        shape = (h, w) if config.mode == "full" else (grid.height(), grid.width())
        self.DeclareAbstractOutputPort(
            "disparity",
            lambda: AbstractValue.Make(np.zeros(shape, np.float32)),
            lambda c, o: o.set_value(c.get_abstract_state(self._state).get_value().disparity),
            prerequisites_of_calc={self.xa_ticket()},
        )

    @property
    def config(self) -> StereoCameraConfig:
        return self._config

    @property
    def X_BC(self) -> RigidTransform:
        return self._X_BC

    def _frame(self, context, X_WC) -> "_Frame":
        """The current frame: its points at the output pixels (placed for display with the
        camera pose X_WC) and the disparity image (in fast mode the output pixels', from their
        depth rendered at those pixels only)."""
        cfg = self._config
        stamp = context.get_time()
        n = int(round(stamp * cfg.rate_hz))
        rng = np.random.default_rng([self._seed, 31337, n])
        u, v = self._uv
        if cfg.mode == "full":
            gl = grey(self._left.Eval(context).data, cfg.image_noise_std, rng)
            gr = grey(self._right.Eval(context).data, cfg.image_noise_std, rng)
            d = disparity_full(gl, gr, self._matcher, cfg.min_texture)
            return _Frame(self._points(d[v, u], gl[v, u], stamp, X_WC), d)
        depth = self._depth.Eval(context).data[:, :, 0]
        d = disparity_from_depth(depth, *fast_draws(depth.shape, cfg, rng), cfg)
        flat_grey = np.full(len(u), 128, np.uint8)
        # Row by row, as the output pixels (u, v) are ordered.
        return _Frame(self._points(d.ravel(), flat_grey, stamp, X_WC), d)

    def points_from(self, disparity: np.ndarray, grey: np.ndarray, stamp: float, X_WC) -> LidarScan:
        """The points of a whole disparity image and its grey image."""
        u, v = self._uv
        return self._points(disparity[v, u], grey[v, u], stamp, X_WC)

    def _points(self, d: np.ndarray, grey_at: np.ndarray, stamp: float, X_WC) -> LidarScan:
        """The points of the disparities ``d`` and grey levels ``grey_at`` at the output pixels."""
        cfg = self._config
        _, v = self._uv
        z = depth_from_disparity(d, cfg.fx, cfg.baseline_m)
        ok = (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)
        p = self._rays[ok] * z[ok, None].astype(np.float32)
        return LidarScan(
            sensor=cfg.name,
            stamp=stamp,
            xyz=p.astype(np.float32),
            intensity=grey_at[ok].astype(np.float32) / 255.0,
            ring=(v[ok] // 16).astype(np.uint16),
            time=np.zeros(int(ok.sum()), np.float32),
            range=z[ok].astype(np.float32),
            slice_times=np.array([stamp]),
            slice_poses=(X_WC,),
            period_s=1.0 / cfg.rate_hz,
            truth_range=np.zeros(0, np.float32),
        )

    def _update(self, context, state):
        X_WB = RigidTransform()
        if self._pose.HasValue(context):
            from pydrake.common.eigen_geometry import Quaternion

            q = self._pose.Eval(context)
            X_WB = RigidTransform(Quaternion(q[3:7] / max(np.linalg.norm(q[3:7]), 1e-12)), q[:3])
        state.get_mutable_abstract_state(self._state).set_value(self._frame(context, X_WB @ self._X_BC))


@dc.dataclass(frozen=True)
class _Frame:
    points: LidarScan = dc.field(default_factory=lambda: LidarScan.empty("stereo"))
    # The disparity image (fast mode: the output pixels'), for whoever reads the disparity port.
    disparity: np.ndarray = dc.field(default_factory=lambda: np.zeros((1, 1), np.float32))

    def __deepcopy__(self, memo):
        return self


def add_stereo_camera(builder, plant, scene_graph, config: StereoCameraConfig, body, seed: int = 0, camera_scene=None):
    """Adds the stereo camera on ``body`` of a MultibodyPlant to a diagram of one's own: the two
    RgbdSensors, the StereoDepth block and the body's pose for it. Returns the StereoDepth block
    (outputs ``points`` (LidarScan layout, body frame), ``depth``, ``disparity``). With a
    ``camera_scene`` (geometry/camera_scene.py) the cameras render from it instead of from
    ``scene_graph``."""
    from lbdrake.vehicle.body_pose import BodyPose7

    pose7 = builder.AddSystem(BodyPose7(int(body.index()), name=f"{config.name}_body_pose"))
    builder.Connect(plant.get_body_poses_output_port(), pose7.GetInputPort("body_poses"))
    frame = plant.GetBodyFrameIdOrThrow(body.index())
    if camera_scene is not None:
        scene_graph, frame = camera_scene.scene_graph, camera_scene.frame_id(frame)
    _, _, stereo = add_stereo_rig(builder, scene_graph, config, frame, seed, pose_port=pose7.GetOutputPort("pose"))
    return stereo


def add_stereo_rig(builder, scene_graph, config: StereoCameraConfig, body_frame_id, seed: int, pose_port=None):
    """Adds the left and right RgbdSensors (on the body frame) and the StereoDepth system;
    returns (left, right, stereo). Registers lbdrake's VTK renderer on first use."""
    from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams

    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))

    def core(info):
        return RenderCameraCore(RENDERER, info, ClippingRange(0.05, 100.0), RigidTransform())

    def depth_camera(info):
        return DepthRenderCamera(core(info), DepthRange(0.1, 50.0))

    color = ColorRenderCamera(core(config.camera_info()), False)
    depth = depth_camera(config.camera_info())
    left = builder.AddSystem(RgbdSensor(body_frame_id, config.X_BC_left(), color, depth))
    left.set_name(f"{config.name}_left")
    right = builder.AddSystem(RgbdSensor(body_frame_id, config.X_BC_right(), color, depth))
    right.set_name(f"{config.name}_right")
    for cam in (left, right):
        builder.Connect(scene_graph.get_query_output_port(), cam.query_object_input_port())
    stereo = builder.AddSystem(StereoDepth(config, seed, config.X_BC_left(), name=f"{config.name}_depth"))
    builder.Connect(left.color_image_output_port(), stereo.GetInputPort("left_image"))
    builder.Connect(right.color_image_output_port(), stereo.GetInputPort("right_image"))
    if config.mode == "fast":
        # The left camera's depth at the output pixels only: the same rays, a sixteenth of the
        # render at stride 4 (the pair stays for whoever records its images).
        grid = builder.AddSystem(RgbdSensor(body_frame_id, config.X_BC_left(), depth_camera(config.grid_camera_info())))
        grid.set_name(f"{config.name}_grid_depth")
        builder.Connect(scene_graph.get_query_output_port(), grid.query_object_input_port())
        builder.Connect(grid.depth_image_32F_output_port(), stereo.GetInputPort("left_depth"))
    if pose_port is not None:
        builder.Connect(pose_port, stereo.GetInputPort("X_WB"))
    return left, right, stereo
