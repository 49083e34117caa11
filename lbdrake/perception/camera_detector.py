"""The pole camera's perception (seed 003 §2.4-2.8), with OpenCV and no learned weights:

1. moving objects: difference against a background image of the empty junction (taken at
   calibration), threshold, morphological clean-up, contours -> bounding boxes;
   Blobs near each other are one object (a walker's dark legs on dark asphalt leave the feet,
   torso and head as separate blobs);
2. one image point per object -> ground plane by a homography from ``cv2.findHomography`` over
   the calibration grid (7 x 7 points over 3 x 3 m in seed 003, §2.5). The point is the box's
   bottom centre by default: the object's ground contact nearest the camera, so the ground
   position does not depend on how tall the object is. Seed 003 used the box centre (§2.8,
   ``image_point: box_centre``), which maps a tall object far beyond its feet: a 1.7 m walker seen
   from a 2.5 m pole lands metres away, and no single correction fits both a walker and a car;
3. multiple-linear-regression correction of the systematic error (the image point of a 3-D
   object is not its footprint's centre), fitted on calibration samples (seed 003 §3.4.1);
4. tracking with identities: constant-velocity Kalman filters with gated association.
The output is a track list with capture times and position sigmas, ready for the V2I link.
"""

import dataclasses as dc
import math

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from lbdrake.errors import ScenarioError
from lbdrake.geometry.camera import project
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.perception import tracking
from lbdrake.perception.latency_queue import LatencyQueue, QueueStats
from lbdrake.sensors.infrastructure_camera import PoleCameraConfig

_CAMERA_TRACK_ID_BASE = 500_000


@dc.dataclass
class CameraDetectorConfig:
    # Largest colour-channel difference to the background that counts as foreground (0-255).
    diff_threshold: int = 25
    min_area_px: int = 12
    # Blobs in the same columns less than this fraction of the taller one's height apart
    # (vertically) are one object.
    merge_gap_frac: float = 0.5
    # The image point mapped to the ground: "bottom_centre" (the ground contact, height-free)
    # or "box_centre" (seed 003 §2.8).
    image_point: str = "bottom_centre"
    # Footprint reported for a detection (the camera does not measure it): the RC car's.
    half_extents: list[float] = dc.field(default_factory=lambda: [0.25, 0.12])
    position_sigma_m: float = 0.05
    # Detection + tracking time after the image is captured: each frame's tracks are released
    # at its capture time + this (latency_queue.py), in order; at most max_queue_length frames
    # in processing (0: no limit), the ones that find it full dropped and counted.
    processing_latency_s: float = 0.0
    max_queue_length: int = 0
    tracker: tracking.TrackerConfig = dc.field(
        default_factory=lambda: tracking.TrackerConfig(measurement_sigma_m=0.05, gate_m=1.5, max_coast_s=1.0)
    )


@dc.dataclass
class InfrastructureCameraConfig(PoleCameraConfig):
    """The infrastructure side of seed 003: the pole camera and its detector."""

    detector: CameraDetectorConfig = dc.field(default_factory=CameraDetectorConfig)

    def validate(self, prefix: str = "infrastructure_camera") -> None:
        super().validate(prefix)
        d = self.detector
        if not (math.isfinite(d.processing_latency_s) and d.processing_latency_s >= 0) or d.max_queue_length < 0:
            raise ScenarioError(
                f"field '{prefix}.detector': processing_latency_s and max_queue_length "
                f"must be >= 0, got {d.processing_latency_s!r} and {d.max_queue_length!r}"
            )
        d.tracker.validate(f"{prefix}.detector.tracker")
        if d.image_point not in IMAGE_POINTS:
            raise ScenarioError(
                f"field '{prefix}.detector.image_point': expected one of {sorted(IMAGE_POINTS)}, got {d.image_point!r}"
            )
        if not (math.isfinite(d.merge_gap_frac) and d.merge_gap_frac >= 0):
            raise ScenarioError(
                f"field '{prefix}.detector.merge_gap_frac': must be a number >= 0, got {d.merge_gap_frac!r}"
            )


@dc.dataclass
class CameraCalibration:
    H: np.ndarray  # image (u, v, 1) -> ground (x, y, 1)
    mlr: np.ndarray  # (2, 3): [x, y] = mlr @ [1, x_h, y_h]
    grid_residual_m: float  # homography error on the grid points
    raw_error_m: float  # mean error of the samples before MLR
    corrected_error_m: float  # after MLR
    background: np.ndarray  # RGB image of the empty scene
    samples: int = 0  # RC-car placements found in calibration

    @property
    def error_reduction(self) -> float:
        return 1.0 - self.corrected_error_m / max(self.raw_error_m, 1e-12)


def grid_homography(X_WC, fx, fy, cx, cy, origin=(0.0, -1.5), size=3.0, n=7, pixel_noise_px=0.0, seed=0):
    """cv2.findHomography from the calibration grid's pixel positions (as a marker detector
    would find them: the exact projection plus ``pixel_noise_px`` of noise) to its ground
    positions. Returns H and the RMS error (m) of the grid points mapped back."""
    xs = origin[0] + np.linspace(0, size, n)
    ys = origin[1] + np.linspace(0, size, n)
    g = np.array([(x, y) for x in xs for y in ys])
    uv = project(np.column_stack([g, np.zeros(len(g))]), X_WC, fx, fy, cx, cy)
    uv = uv + np.random.default_rng([seed, 7, 7]).normal(0.0, pixel_noise_px, uv.shape)
    H, _ = cv2.findHomography(uv.astype(np.float64), g.astype(np.float64))
    back = to_ground(H, uv)
    return H, float(np.sqrt(np.mean(np.sum((back - g) ** 2, axis=1))))


def to_ground(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    q = np.column_stack([uv, np.ones(len(uv))]) @ H.T
    return q[:, :2] / q[:, 2:3]


def fit_mlr(raw_xy: np.ndarray, true_xy: np.ndarray) -> np.ndarray:
    """Least-squares [x, y]_true = A [1, x, y]_raw (seed 003's multiple linear regression)."""
    X = np.column_stack([np.ones(len(raw_xy)), raw_xy])
    A, *_ = np.linalg.lstsq(X, true_xy, rcond=None)
    return A.T


def apply_mlr(A: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones(len(xy)), xy]) @ A.T


def group_boxes(boxes, gap_frac: float, slack_px: int = 6) -> list[tuple]:
    """Boxes (x, y, w, h) merged where they overlap in columns (to within ``slack_px``: noise
    splits a blob by a few pixels) and their vertical gap is at most ``gap_frac`` of the taller
    one's height (plus the slack), repeated on the merged boxes until none merge: the
    stacked parts of one object (feet, torso and head of a walker in dark trousers; a car's body
    and cabin; fragments inside a near object's box). Objects side by side in the image stay
    apart, however tall."""
    groups = [tuple(int(v) for v in b) for b in boxes]
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                if _stacked(groups[i], groups[j], gap_frac, slack_px):
                    groups[i] = union_box([groups[i], groups.pop(j)])
                    merged = True
                    break
            if merged:
                break
    return sorted(groups)


def _stacked(a, b, gap_frac: float, slack_px: int) -> bool:
    (xa, ya, wa, ha), (xb, yb, wb, hb) = a, b
    columns = xa <= xb + wb + slack_px and xb <= xa + wa + slack_px
    return columns and max(yb - (ya + ha), ya - (yb + hb)) <= gap_frac * max(ha, hb) + slack_px


def union_box(boxes) -> tuple:
    x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    return (x0, y0, max(b[0] + b[2] for b in boxes) - x0, max(b[1] + b[3] for b in boxes) - y0)


IMAGE_POINTS = {"bottom_centre": (0.5, 1.0), "box_centre": (0.5, 0.5)}


def grounded(boxes, image_height: int) -> list[tuple]:
    """The boxes whose bottom edge is inside the image: a box cut off by the image's lower border
    does not show where the object meets the ground (its feet are out of view), and mapping its
    cut edge to the ground would misplace it by up to its height."""
    return [b for b in boxes if b[1] + b[3] < image_height - 1]


def image_points(boxes, image_point: str) -> np.ndarray:
    """The pixel (u, v) of each box (x, y, w, h) that is mapped to the ground."""
    fu, fv = IMAGE_POINTS[image_point]
    return np.array([(x + fu * w, y + fv * h) for x, y, w, h in boxes], dtype=np.float64).reshape(-1, 2)


def detect_blobs(image_rgb: np.ndarray, background_rgb: np.ndarray, config: CameraDetectorConfig):
    """Bounding boxes (x, y, w, h) of the moving objects: the largest per-channel difference to
    the background (a red car on grey asphalt differs in hue more than in brightness),
    threshold, open/close, external contours."""
    r, g, b = cv2.split(cv2.absdiff(image_rgb, background_rgb))
    diff = cv2.max(cv2.max(r, g), b)
    _, mask = cv2.threshold(diff, config.diff_threshold, 255, cv2.THRESH_BINARY)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k, iterations=2)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [cv2.boundingRect(c) for c in contours if cv2.contourArea(c) >= config.min_area_px]


class ReadNoise:
    """Gaussian read noise of the image sensor (1 sigma in grey levels), drawn from the seed
    once as a bank of frames; each image gets one of them, shifted by a random offset."""

    def __init__(self, sigma: float, shape, seed: int, frames: int = 8):
        self.sigma = float(sigma)
        self.shape = tuple(shape)
        rng = np.random.default_rng([seed, 30303])
        # Drawn in single precision: 7 M values per bank, a tenth of a second per detector in double.
        self._bank = (
            [np.rint(sigma * rng.standard_normal(shape, dtype=np.float32)).astype(np.int16) for _ in range(frames)]
            if sigma > 0
            else []
        )
        self._seed = int(seed)

    def frame(self, k: int):
        if not self._bank:
            return None
        rng = np.random.default_rng([self._seed, 30304, k])
        i, dy, dx = rng.integers(len(self._bank)), rng.integers(64), rng.integers(64)
        return np.roll(self._bank[i], (dy, dx), axis=(0, 1))


# The most the camera's automatic gain amplifies (18 dB, a typical security camera's limit).
MAX_GAIN = 8.0


def expose(image_rgba: np.ndarray, brightness: float = 1.0, noise=None) -> np.ndarray:
    """The RGB image the camera delivers: the rendered scene scaled by the light level, plus
    read noise (an int16 image or None), then the camera's automatic gain restoring the exposure.
    In low light the signal drops and the read noise stays, so the gain amplifies the noise and
    the quantisation of the dark image (brightness 0.35: noise x 2.9, 90 grey levels left); below
    1 / MAX_GAIN the image stays dark."""
    rgb = cv2.cvtColor(image_rgba, cv2.COLOR_RGBA2RGB)
    if brightness != 1.0:
        rgb = cv2.convertScaleAbs(rgb, alpha=brightness)
    if noise is not None:
        rgb = cv2.add(rgb.astype(np.int16), noise).clip(0, 255).astype(np.uint8)
    if brightness < 1.0:
        rgb = cv2.convertScaleAbs(rgb, alpha=min(1.0 / brightness, MAX_GAIN))
    return rgb


class CameraDetector(LeafSystem):
    """Input ``image`` (the pole camera, RGBA). Outputs ``tracks`` (ObstacleList, source
    "camera", stamps = capture times; each frame's released ``processing_latency_s`` after its
    capture) and ``queue_stats`` (QueueStats: frames waiting, released, dropped)."""

    def __init__(
        self,
        config: CameraDetectorConfig,
        rate_hz: float,
        brightness: float = 1.0,
        noise_sigma: float = 0.0,
        seed: int = 0,
        calibration: CameraCalibration | None = None,
        name: str = "camera_detector",
    ):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._cal = calibration
        self._brightness = brightness
        self._noise_sigma = noise_sigma
        self._noise = None  # a constant bank, made at the first image (its size)
        self._seed = int(seed)
        self._rate = rate_hz
        self._image = self.DeclareAbstractInputPort("image", AbstractValue.Make(ImageRgba8U(1, 1)))
        queue = LatencyQueue(config.processing_latency_s, config.max_queue_length)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_DetState(queue=queue)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)
        ticket = {self.xa_ticket(), self.time_ticket()}
        self.DeclareAbstractOutputPort(
            "tracks",
            lambda: AbstractValue.Make(ObstacleList()),
            lambda c, o: o.set_value(self._queue(c).output(c.get_time(), ObstacleList())),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "queue_stats",
            len(QueueStats.get_fields()),
            lambda c, o: o.SetFromVector(self._queue(c).stats(c.get_time())[:]),
            prerequisites_of_calc=ticket,
        )

    def _queue(self, context) -> LatencyQueue:
        return context.get_abstract_state(self._state).get_value().queue

    @property
    def calibration(self) -> CameraCalibration | None:
        return self._cal

    def set_calibration(self, calibration: CameraCalibration) -> None:
        """Set once after the diagram is built (the calibration renders through it), before any
        context is simulated; the calibration is configuration, like the camera's intrinsics."""
        self._cal = calibration

    def locate(self, image_rgba: np.ndarray, frame: int = 0) -> np.ndarray:
        """Ground positions (N, 2) of the moving objects in one image, MLR-corrected."""
        if self._cal is None:
            raise RuntimeError(f"{self.get_name()}: not calibrated (call set_calibration before simulating)")
        if self._noise is None or self._noise.shape != image_rgba.shape[:2] + (3,):
            self._noise = ReadNoise(self._noise_sigma, image_rgba.shape[:2] + (3,), self._seed)
        rgb = expose(image_rgba, self._brightness, self._noise.frame(frame))
        boxes = grounded(
            group_boxes(detect_blobs(rgb, self._cal.background, self._config), self._config.merge_gap_frac),
            rgb.shape[0],
        )
        if not boxes:
            return np.zeros((0, 2))
        return apply_mlr(self._cal.mlr, to_ground(self._cal.H, image_points(boxes, self._config.image_point)))

    def _update(self, context, state):
        slot = state.get_mutable_abstract_state(self._state)
        s: _DetState = slot.get_value()
        t = context.get_time()
        xy = self.locate(self._image.Eval(context).data, frame=int(round(t * self._rate)))
        cfg = self._config
        dets = [_Det((float(p[0]), float(p[1])), tuple(cfg.half_extents), 0.0) for p in xy]
        tracker = tracking.step(s.tracker, dets, t, cfg.tracker)
        out = []
        for tr in tracker.tracks:
            if tr.hits < cfg.tracker.confirm_hits:
                continue
            # The newest estimate, stamped with its time (a coasting track's: its prediction to now).
            v = (float(tr.x[2]), float(tr.x[3]))
            yaw = math.atan2(v[1], v[0]) if math.hypot(*v) > 0.2 else 0.0
            out.append(
                Obstacle(
                    id=_CAMERA_TRACK_ID_BASE + tr.id,
                    name="",
                    source="camera",
                    stamp=tr.stamp,
                    p_W=(float(tr.x[0]), float(tr.x[1])),
                    yaw=yaw,
                    half_extents=tuple(cfg.half_extents),
                    v_W=v,
                    position_sigma=tr.position_sigma,
                    velocity_sigma=tr.velocity_sigma,
                )
            )
        queue = s.queue.advance(t).push(ObstacleList(tuple(out), stamp=t), capture_s=t, produced_s=t)
        slot.set_value(_DetState(tracker, queue, len(dets)))


@dc.dataclass(frozen=True)
class _Det:
    p_W: tuple
    half_extents: tuple
    yaw: float


@dc.dataclass(frozen=True)
class _DetState:
    tracker: tracking.TrackerState = tracking.TrackerState()
    queue: LatencyQueue = LatencyQueue()  # of the frames' track lists
    detections: int = 0

    def __deepcopy__(self, memo):
        return self
