"""A ray-cast lidar for Drake: real beam tables, per-point time, motion distortion.

A spinning lidar fires its columns over the rotation period (clockwise seen from above, as
Velodyne and Hesai units turn), each column's lasers one after another. The ``Lidar`` system
casts a revolution in ``slices_per_revolution`` slices, each from the sensor pose at the slice's
mid time, so a moving vehicle gets the motion-distorted scan a real unit delivers (seed 001
§4.4). Every point carries its firing time since the scan start.

Measurement model: range noise N(0, sigma) at the preset's accuracy; no return inside the
minimum range, beyond the maximum range or from open sky; received power
P = rho cos(theta) / R^2 (seed 001 eq. 2.2, rho the surface reflectivity, theta the incidence
angle, R in m) reported as ``intensity``; the return probability is a logistic function of
log P centred where a ``max_range_reflectivity`` target at normal incidence sits at max range.
All randomness comes from the scenario seed, the lidar index and the scan and slice number.

The slice events only record the sensor and moving-body poses; the whole revolution is cast
in one batch once its last slice time has passed (the static scene once for all rays, each
moving body with its pose at each ray's slice), and published at the first slice of the next
revolution, in the sensor frame as fired (points of different slices are in the sensor frame at their own times: raw, not
deskewed), with the true sensor poses at the slice times for mapping and tests.
"""

import dataclasses as dc
import fnmatch
import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.perception import PointCloud
from pydrake.systems.framework import LeafSystem

from lbdrake.errors import ScenarioError
from lbdrake.messages import LidarScan
from lbdrake.sensors.lidar_presets import PRESETS, LidarPreset

# What one lidar may cost to simulate (``LidarConfig._check_cost``): the rays of its beam pattern
# (~30 bytes each), the rays cast per second (VLP-16: 288 000; the densest real units ~3.5
# million) and the slice events per second (default 360).
MAX_RAYS_PER_REVOLUTION = 2_000_000
MAX_RAYS_PER_S = 5e6
MAX_ROTATION_RATE_HZ = 100.0
MAX_SLICES_PER_S = 10_000.0


@dc.dataclass
class MountConfig:
    """Pose of a sensor frame S on a vehicle body B (X_BS): translation in m, roll-pitch-yaw in deg."""

    xyz: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.586])
    rpy_deg: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])

    def transform(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.radians(self.rpy_deg)), np.asarray(self.xyz, float))


@dc.dataclass
class LidarConfig:
    name: str = "top_lidar"
    # One of lidar_presets.PRESETS, or "custom" with beam_elevations_deg.
    preset: str = "VLP-16"
    mount: MountConfig = dc.field(default_factory=MountConfig)
    # Overrides of the preset (0 or empty: the preset's value).
    beam_elevations_deg: list[float] = dc.field(default_factory=list)
    azimuth_step_deg: float = 0.0
    rotation_rate_hz: float = 0.0
    horizontal_fov_deg: float = 0.0
    min_range_m: float = 0.0
    max_range_m: float = 0.0
    range_sigma_m: float = -1.0
    # Centre of the horizontal field of view, from the sensor's x axis, counter-clockwise.
    fov_center_deg: float = 0.0
    # Azimuth where a revolution starts (the driver's cut angle); 180: behind the sensor.
    scan_start_azimuth_deg: float = 180.0
    slices_per_revolution: int = 36
    range_noise: bool = True
    # Width of the return-probability step in natural-log units of received power.
    detection_softness: float = 0.5
    # Colour of the Meshcat cloud: "intensity" or "ring".
    colour_by: str = "intensity"

    def validate(self, prefix: str) -> None:
        if self.preset != "custom" and self.preset not in PRESETS:
            raise ScenarioError(
                f"field '{prefix}.preset': unknown lidar preset '{self.preset}' "
                f"(one of {', '.join(PRESETS)}, or custom)"
            )
        if self.preset == "custom" and not self.beam_elevations_deg:
            raise ScenarioError(f"field '{prefix}.beam_elevations_deg': empty beam table (a custom lidar needs one)")
        if any(not (-90.0 < e < 90.0) for e in self.beam_elevations_deg):
            raise ScenarioError(f"field '{prefix}.beam_elevations_deg': elevations must lie within (-90, 90) deg")
        m = self.mount
        if len(m.xyz) != 3 or len(m.rpy_deg) != 3 or not all(map(math.isfinite, [*m.xyz, *m.rpy_deg])):
            raise ScenarioError(
                f"field '{prefix}.mount': not a valid transform (xyz and rpy_deg need three finite numbers each)"
            )
        # 0 means "the preset's value"; written as `not v >= 0` so that NaN fails too.
        for name in ("azimuth_step_deg", "rotation_rate_hz", "min_range_m", "max_range_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0, got {getattr(self, name)}")
        if not 0 <= self.horizontal_fov_deg <= 360:
            raise ScenarioError(
                f"field '{prefix}.horizontal_fov_deg': must be in (0, 360], got {self.horizontal_fov_deg}"
            )
        if self.preset == "custom" and not (
            self.azimuth_step_deg > 0
            and self.rotation_rate_hz > 0
            and self.horizontal_fov_deg > 0
            and self.max_range_m > 0
        ):
            raise ScenarioError(
                f"field '{prefix}': a custom lidar needs azimuth_step_deg, "
                "rotation_rate_hz, horizontal_fov_deg and max_range_m > 0"
            )
        for name in ("range_sigma_m", "fov_center_deg", "scan_start_azimuth_deg"):
            if not math.isfinite(getattr(self, name)):
                raise ScenarioError(f"field '{prefix}.{name}': must be a finite number, got {getattr(self, name)}")
        if self.slices_per_revolution < 1:
            raise ScenarioError(f"field '{prefix}.slices_per_revolution': must be >= 1")
        if not self.detection_softness > 0:
            raise ScenarioError(f"field '{prefix}.detection_softness': must be > 0")
        if self.colour_by not in ("intensity", "ring"):
            raise ScenarioError(f"field '{prefix}.colour_by': 'intensity' or 'ring'")
        spec = self.resolved()
        if spec.min_range_m >= spec.max_range_m:
            raise ScenarioError(f"field '{prefix}.min_range_m': must be below max_range_m")
        self._check_cost(prefix, spec)

    def _check_cost(self, prefix: str, spec: LidarPreset) -> None:
        """What the lidar costs to simulate, estimated before anything is built: its beam pattern
        (memory), the rays cast per second and the slice events per second (time)."""
        if spec.azimuth_step_deg > spec.horizontal_fov_deg:
            raise ScenarioError(
                f"field '{prefix}.azimuth_step_deg': {spec.azimuth_step_deg:g} deg is wider "
                f"than the field of view ({spec.horizontal_fov_deg:g} deg)"
            )
        # A spinning lidar's pattern holds a whole revolution (the columns outside its field of
        # view are masked), a solid-state one its field of view (beam_pattern).
        span = 360.0 if spec.spinning else spec.horizontal_fov_deg
        per_rev = spec.channels * (round(span / spec.azimuth_step_deg) + (0 if spec.spinning else 1))
        if per_rev > MAX_RAYS_PER_REVOLUTION:
            field = "azimuth_step_deg" if self.azimuth_step_deg > 0 else "beam_elevations_deg"
            raise ScenarioError(
                f"field '{prefix}.{field}': the beam pattern would hold {per_rev:.3g} rays per "
                f"revolution ({spec.channels} beams x {span:g} / {spec.azimuth_step_deg:g} deg "
                f"columns), beyond {MAX_RAYS_PER_REVOLUTION:.0e} (memory)"
            )
        per_s = spec.channels * spec.columns * spec.rotation_rate_hz
        if per_s > MAX_RAYS_PER_S:
            raise ScenarioError(
                f"field '{prefix}.rotation_rate_hz': the lidar would cast {per_s:.3g} rays per second "
                f"({spec.channels} beams x {spec.columns} columns x {spec.rotation_rate_hz:g} Hz), "
                f"beyond {MAX_RAYS_PER_S:.0e} (real lidars give up to ~3.5e6 points/s)"
            )
        if not spec.rotation_rate_hz <= MAX_ROTATION_RATE_HZ:
            raise ScenarioError(
                f"field '{prefix}.rotation_rate_hz': must be in (0, {MAX_ROTATION_RATE_HZ:g}] Hz "
                f"(spinning lidars turn at 5-20 Hz), got {spec.rotation_rate_hz:g}"
            )
        events = self.slices_per_revolution * spec.rotation_rate_hz
        if events > MAX_SLICES_PER_S:
            raise ScenarioError(
                f"field '{prefix}.slices_per_revolution': {self.slices_per_revolution} slices x "
                f"{spec.rotation_rate_hz:g} Hz = {events:.3g} slice events per second, beyond "
                f"{MAX_SLICES_PER_S:g}"
            )

    def resolved(self) -> LidarPreset:
        """The preset with this config's overrides applied."""
        if self.preset == "custom":
            base = LidarPreset(
                name="custom",
                elevations_deg=(),
                azimuth_step_deg=1.0,
                rotation_rate_hz=10.0,
                horizontal_fov_deg=360.0,
                min_range_m=0.1,
                max_range_m=100.0,
                range_sigma_m=0.02,
                laser_firing_dt_s=0.0,
            )
        else:
            base = PRESETS[self.preset]
        over = {}
        if self.beam_elevations_deg:
            over["elevations_deg"] = tuple(float(e) for e in self.beam_elevations_deg)
        for name in ("azimuth_step_deg", "rotation_rate_hz", "horizontal_fov_deg", "min_range_m", "max_range_m"):
            if getattr(self, name) > 0:
                over[name] = float(getattr(self, name))
        if self.range_sigma_m >= 0:
            over["range_sigma_m"] = self.range_sigma_m
        return dc.replace(base, **over)


@dc.dataclass(frozen=True)
class BeamPattern:
    """Every ray of one revolution in firing order."""

    directions_S: np.ndarray  # (N, 3) unit vectors in the sensor frame
    time: np.ndarray  # (N,) firing time since scan start (s)
    ring: np.ndarray  # (N,) beam rank by elevation, 0 lowest
    slice_start: np.ndarray  # (slices + 1,) index of the first ray of each slice
    period_s: float
    slices: int


def beam_pattern(spec: LidarPreset, config: LidarConfig) -> BeamPattern:
    elev = np.radians(np.asarray(spec.elevations_deg, float))
    n_beams = len(elev)
    ring = np.argsort(np.argsort(elev, kind="stable"), kind="stable")
    period = 1.0 / spec.rotation_rate_hz
    step = math.radians(spec.azimuth_step_deg)
    if spec.spinning:
        n_cols = int(round(2 * math.pi / step))
        col_dt = period / n_cols
        start = math.radians(config.scan_start_azimuth_deg)
        t_col = np.arange(n_cols) * col_dt
        t = (t_col[:, None] + np.arange(n_beams)[None, :] * spec.laser_firing_dt_s).ravel()
        az = start - 2 * math.pi * t / period  # clockwise
        fov = math.radians(spec.horizontal_fov_deg)
        centre = math.radians(config.fov_center_deg)
        # Whole columns in or out of the sector [centre - fov/2, centre + fov/2).
        az_col = start - 2 * math.pi * t_col / period
        rel = (az_col - centre + math.pi) % (2 * math.pi) - math.pi
        in_col = (rel >= -fov / 2 - 1e-9) & (rel < fov / 2 - 1e-9)
        keep = np.repeat(in_col, n_beams) if spec.horizontal_fov_deg < 360 else np.ones(len(t), bool)
    else:
        # Solid state: columns swept left to right across the field of view over the frame.
        fov = math.radians(spec.horizontal_fov_deg)
        n_cols = int(round(fov / step)) + 1
        col_dt = period / n_cols
        t = (np.arange(n_cols)[:, None] * col_dt + np.zeros(n_beams)[None, :]).ravel()
        az = math.radians(config.fov_center_deg) + fov / 2 - np.arange(n_cols) * step
        az = np.repeat(az, n_beams)
        keep = np.ones(len(t), bool)
    el = np.tile(elev, n_cols)
    rings = np.tile(ring, n_cols)
    t, az, el, rings = t[keep], az[keep], el[keep], rings[keep]
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1).astype(np.float32)
    slices = config.slices_per_revolution
    edges = np.searchsorted(t, np.arange(slices + 1) * period / slices - 1e-12)
    edges[-1] = len(t)
    return BeamPattern(
        directions_S=d,
        time=t.astype(np.float32),
        ring=rings.astype(np.uint16),
        slice_start=edges,
        period_s=period,
        slices=slices,
    )


def reflectivity_table(geometries, patterns: dict, default: float) -> np.ndarray:
    """Per raycaster geometry, the reflectivity of the first matching glob in ``patterns``
    (matched against the scoped geometry name, then the frame name), else ``default``. The
    mapping's order is the precedence: the scenario loader puts the patterns a user wrote first."""
    out = np.full(len(geometries) + 1, default, dtype=float)  # last entry: misses
    for k, g in enumerate(geometries):
        for pat, rho in patterns.items():
            if fnmatch.fnmatch(g.name, pat) or fnmatch.fnmatch(g.frame_name, pat):
                out[k] = rho
                break
    return out


class Lidar(LeafSystem):
    """Input ``query`` (SceneGraph QueryObject). Outputs ``scan`` (LidarScan), ``point_cloud``
    (Drake PointCloud in the sensor frame, coloured by intensity or ring) and ``X_WS`` (true
    sensor pose at the end of the scan, to place the cloud)."""

    def __init__(
        self,
        config: LidarConfig,
        raycaster,
        body_frame_id,
        seed: int,
        index: int = 0,
        reflectivity: dict | None = None,
        default_reflectivity: float = 0.5,
    ):
        super().__init__()
        self.set_name(config.name)
        self._config = config
        self._spec = config.resolved()
        self._pattern = beam_pattern(self._spec, config)
        self._raycaster = raycaster
        self._body_frame = body_frame_id
        self._X_BS = config.mount.transform()
        self._seed = int(seed)
        self._index = int(index)
        self._rho = reflectivity_table(raycaster.geometries, reflectivity or {}, default_reflectivity)
        spec = self._spec
        self._log_p50 = math.log(spec.max_range_reflectivity / spec.max_range_m**2)
        # Above this power (z > 9) the return probability exceeds 0.9998: kept without a draw.
        self._p_sure = math.exp(self._log_p50 + 9.0 * config.detection_softness)
        self._rho32 = self._rho.astype(np.float32)
        self._slice_dt = self._pattern.period_s / self._pattern.slices
        # A cone around each slice's directions (sensor frame), to cull moving bodies per slice.
        p = self._pattern
        self._cone_axes = np.zeros((p.slices, 3))
        self._cone_half = np.zeros(p.slices)
        for k in range(p.slices):
            d = p.directions_S[p.slice_start[k] : p.slice_start[k + 1]].astype(float)
            if len(d):
                a = d.mean(axis=0)
                a /= max(np.linalg.norm(a), 1e-9)
                self._cone_axes[k] = a
                self._cone_half[k] = float(np.arccos(np.clip(d @ a, -1, 1)).max())

        self._query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        # The slice records are a vector (discrete state), not abstract state: after every
        # abstract-state update Drake asks each system of the diagram for its witness functions
        # (~2.6 us a Python system), and the slices are the diagram's most frequent events. A
        # record: [revolution, t, X_WS (3 x 4), X_WF (3 x 4) of each moving frame]; two
        # revolutions' rows alternate, so the one being cast is never the one being recorded.
        self._frames = tuple(raycaster.dynamic_frames)
        self._record_size = 2 + 12 * (1 + len(self._frames))
        records = np.zeros((2 * p.slices, self._record_size))
        records[:, 0] = -1.0  # no revolution recorded
        self._records = self.DeclareDiscreteState(records.ravel())
        self._scan = self.DeclareAbstractState(AbstractValue.Make(LidarScan.empty(config.name)))
        # Slice k of every revolution at offset_k + m period (one event per slice), so that the
        # publishing event, every period from slice 0's offset, is at slice 0's own times to the
        # bit (n slices of period / S each need not add up to n / S periods in floating point).
        self._slice_offsets = tuple((k + 0.5) * self._slice_dt for k in range(p.slices))
        for offset in self._slice_offsets:
            self.DeclarePeriodicDiscreteUpdateEvent(p.period_s, offset, self._on_slice)
        # A revolution is cast and published at the first slice time of the next one.
        self.DeclarePeriodicUnrestrictedUpdateEvent(p.period_s, self._slice_offsets[0], self._publish)
        self.DeclareAbstractOutputPort(
            "scan",
            lambda: AbstractValue.Make(LidarScan.empty(config.name)),
            self._calc_scan,
            prerequisites_of_calc={self.xa_ticket()},
        )
        self.DeclareAbstractOutputPort(
            "point_cloud",
            lambda: AbstractValue.Make(PointCloud()),
            self._calc_cloud,
            prerequisites_of_calc={self.xa_ticket()},
        )
        self.DeclareAbstractOutputPort(
            "X_WS",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc={self.xa_ticket()},
        )

    @property
    def spec(self) -> LidarPreset:
        return self._spec

    @property
    def pattern(self) -> BeamPattern:
        return self._pattern

    @property
    def X_BS(self) -> RigidTransform:
        return self._X_BS

    @property
    def rays_per_revolution(self) -> int:
        return len(self._pattern.time)

    # -- casting ---------------------------------------------------------------------------------

    def cast_revolution(self, X_WS: np.ndarray, X_WF: dict, scan_index: int):
        """Casts all slices of one revolution, slice k from sensor pose X_WS[k] (S, 4, 4) with
        every moving frame at X_WF[frame][k]: (xyz_S, intensity, ring, time, range, truth)."""
        p = self._pattern
        rays = _slice_rays(p.directions_S, p.slice_start, np.ascontiguousarray(X_WS, dtype=np.float64))
        axes = np.einsum("kij,kj->ki", X_WS[:, :3, :3], self._cone_axes)
        hits = self._raycaster.cast_prepared(rays, p.slice_start, X_WF, segment_cones=(axes, self._cone_half))
        return self._measure(
            hits,
            p.directions_S,
            rays[:, 3:],
            p.ring,
            p.time,
            np.random.default_rng([self._seed, self._index, scan_index]),
        )

    def _measure(self, hits, d_S, d_W, ring, t, rng):
        spec = self._spec
        r = hits.t_hit  # inf where nothing was hit
        # Return with probability sigmoid((ln P - ln P50) / softness). Far above the threshold
        # (z > 9) that is above 0.9998, so only the weak returns draw a random number.
        power, keep, weak = _received_power(
            r,
            hits.geometry,
            hits.normal_W,
            d_W,
            self._rho32,
            np.float32(spec.min_range_m),
            np.float32(spec.max_range_m),
            np.float32(self._p_sure),
        )
        if len(weak):
            with np.errstate(divide="ignore", over="ignore"):
                z = (np.log(np.maximum(power[weak], 1e-30)) - self._log_p50) / self._config.detection_softness
            u = rng.random(len(weak), dtype=np.float32)
            keep[weak] = u < 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))
        n = int(np.count_nonzero(keep))
        noise = (
            rng.standard_normal(n, dtype=np.float32) * np.float32(spec.range_sigma_m)
            if self._config.range_noise
            else np.zeros(n, np.float32)
        )
        return _returns(keep, d_S, r, noise, power, ring, t)

    @property
    def slice_offsets_s(self) -> tuple:
        """Slice k's event times are ``slice_offsets_s[k]`` + m ``pattern.period_s``; a scan is
        published at slice 0's."""
        return self._slice_offsets

    def _on_slice(self, context, discrete_state):
        """Records the sensor and moving-body poses at a slice's mid time, as numbers: the
        QueryObject's poses are views of SceneGraph's pose cache, which the next steps
        overwrite (kept as they are, every slice would see the moving bodies where they are
        when the revolution is cast)."""
        t = context.get_time()
        n = int(round((t - 0.5 * self._slice_dt) / self._slice_dt))
        slices = self._pattern.slices
        k, revolution = n % slices, n // slices
        query = self._query.Eval(context)
        X_WS = query.GetPoseInWorld(self._body_frame) @ self._X_BS
        poses = [X_WS] + [query.GetPoseInWorld(f) for f in self._frames]
        record = np.concatenate([[revolution, t]] + [X.GetAsMatrix4()[:3].ravel() for X in poses])
        row = (revolution % 2) * slices + k
        values = discrete_state.get_mutable_vector(self._records).get_mutable_value()
        values[row * self._record_size : (row + 1) * self._record_size] = record

    def _publish(self, context, state):
        """Casts the revolution that has just ended, once every one of its slices is recorded
        (not the first, when a run begins mid-way through it), and publishes it."""
        p = self._pattern
        revolution = int(round((context.get_time() - 0.5 * self._slice_dt) / p.period_s)) - 1
        if revolution < 0:
            return
        rows = (revolution % 2) * p.slices
        records = context.get_discrete_state(self._records).value().reshape(2 * p.slices, self._record_size)
        records = records[rows : rows + p.slices]
        if not np.all(records[:, 0] == revolution):
            return
        X = np.zeros((p.slices, 1 + len(self._frames), 4, 4))
        X[:, :, :3, :] = records[:, 2:].reshape(p.slices, 1 + len(self._frames), 3, 4)
        X[:, :, 3, 3] = 1.0
        X_WS_all = np.ascontiguousarray(X[:, 0])
        X_WF_all = {f: np.ascontiguousarray(X[:, 1 + i]) for i, f in enumerate(self._frames)}
        part = self.cast_revolution(X_WS_all, X_WF_all, revolution)
        times = records[:, 1].copy()
        state.get_mutable_abstract_state(self._scan).set_value(
            LidarScan.from_parts(
                self._config.name,
                times[0] - 0.5 * self._slice_dt,
                part,
                times,
                [RigidTransform(M) for M in X_WS_all],
                p.period_s,
            )
        )

    # -- outputs ---------------------------------------------------------------------------------

    def _calc_scan(self, context, output):
        output.set_value(context.get_abstract_state(self._scan).get_value())

    def _calc_cloud(self, context, output):
        scan = context.get_abstract_state(self._scan).get_value()
        output.set_value(scan.to_point_cloud(self._config.colour_by))

    def _calc_pose(self, context, output):
        output.set_value(context.get_abstract_state(self._scan).get_value().X_WS_end)


# The per-ray loops of a scan, compiled: numpy spent as long on its temporaries (a column-wise
# dot product, gathers of (N, 3) rows) as Open3D on the cast. Each product and sum is in float32
# in numpy's order, so the scan is the same bit for bit.


@intrinsic
def _fma32(typingctx, a, b, c):
    """a * b + c in float32 rounded once (LLVM's fma: one instruction where the CPU has it)."""

    def codegen(context, builder, signature, args):
        f32 = ir.FloatType()
        return builder.call(builder.module.declare_intrinsic("llvm.fma", [f32], ir.FunctionType(f32, [f32] * 3)), args)

    return types.float32(types.float32, types.float32, types.float32), codegen


@numba.njit(cache=True)
def _slice_rays(d_S, slice_start, X_WS):
    """(N, 6) float32 [origin, direction] world rays: slice k's directions rotated by X_WS[k]
    (rounded to float32), as fused multiply-adds: numpy's float32 matmul (BLAS sgemm) here
    gave the same bits."""
    rays = np.empty((len(d_S), 6), np.float32)
    R = np.empty((3, 3), np.float32)
    for k in range(len(slice_start) - 1):
        for a in range(3):
            for b in range(3):
                R[a, b] = np.float32(X_WS[k, a, b])
        o0, o1, o2 = np.float32(X_WS[k, 0, 3]), np.float32(X_WS[k, 1, 3]), np.float32(X_WS[k, 2, 3])
        for i in range(slice_start[k], slice_start[k + 1]):
            d0, d1, d2 = d_S[i, 0], d_S[i, 1], d_S[i, 2]
            rays[i, 0], rays[i, 1], rays[i, 2] = o0, o1, o2
            for a in range(3):
                rays[i, 3 + a] = _fma32(d2, R[a, 2], _fma32(d1, R[a, 1], d0 * R[a, 0]))
    return rays


@numba.njit(cache=True)
def _received_power(r, geometry, normal_W, d_W, rho, r_min, r_max, p_sure):
    """Per ray P = rho cos(theta) / R^2; whether it returns for sure (in range and above
    ``p_sure``) and the indices of the weak returns (in range, below it) that draw for theirs."""
    n = len(r)
    power = np.empty(n, np.float32)
    keep = np.zeros(n, np.bool_)
    weak = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        cos_inc = abs(normal_W[i, 0] * d_W[i, 0] + normal_W[i, 1] * d_W[i, 1] + normal_W[i, 2] * d_W[i, 2])
        power[i] = rho[geometry[i]] * cos_inc / (r[i] * r[i])  # geometry -1 (a miss): rho's last
        if r[i] >= r_min and r[i] <= r_max:
            if power[i] > p_sure:
                keep[i] = True
            else:
                weak[m] = i
                m += 1
    return power, keep, weak[:m]


@numba.njit(cache=True)
def _returns(keep, d_S, r, noise, power, ring, t):
    """The kept rays' points in the sensor frame at their noisy ranges: (xyz_S, intensity, ring,
    time, range, true range)."""
    n = len(noise)
    xyz = np.empty((n, 3), np.float32)
    intensity = np.empty(n, np.float32)
    rings = np.empty(n, ring.dtype)
    times = np.empty(n, t.dtype)
    r_meas = np.empty(n, np.float32)
    truth = np.empty(n, np.float32)
    j = 0
    for i in range(len(keep)):
        if keep[i]:
            truth[j] = r[i]
            r_meas[j] = r[i] + noise[j]
            for a in range(3):
                xyz[j, a] = d_S[i, a] * r_meas[j]
            intensity[j], rings[j], times[j] = power[i], ring[i], t[i]
            j += 1
    return xyz, intensity, rings, times, r_meas, truth


def add_lidar(
    builder,
    plant,
    scene_graph,
    config: LidarConfig,
    body,
    seed: int = 0,
    index: int = 0,
    reflectivity: dict | None = None,
    default_reflectivity: float = 0.5,
    raycaster=None,
) -> Lidar:
    """Adds a ``Lidar`` mounted on ``body`` (at ``config.mount``) to a diagram of one's own, in the
    spirit of Drake's ``ApplyCameraConfig``: Drake has no lidar, this is one.

    ``plant`` must be finalized. The scene is mirrored into Open3D once (everything welded to
    the world is static; other bodies are cast in their own frames at their poses from the
    query port), leaving out the bodies welded to ``body`` so the lidar never sees its carrier.
    Pass ``raycaster`` to share one mirror between several lidars on the same body. Connects the
    scene graph's query port; returns the block (outputs ``scan`` (LidarScan, XYZIRT),
    ``point_cloud`` and ``X_WS``)."""
    from lbdrake.geometry.bodies import static_body_poses
    from lbdrake.geometry.scene_raycaster import SceneRaycaster

    if raycaster is None:
        carrier = [
            plant.GetBodyFrameIdOrThrow(b.index())
            for b in plant.GetBodiesWeldedTo(body)
            if b.index() != plant.world_body().index()
        ]
        raycaster = SceneRaycaster(scene_graph.model_inspector(), static_body_poses(plant), exclude_frames=carrier)
    lidar = builder.AddSystem(
        Lidar(
            config,
            raycaster,
            plant.GetBodyFrameIdOrThrow(body.index()),
            seed=seed,
            index=index,
            reflectivity=reflectivity,
            default_reflectivity=default_reflectivity,
        )
    )
    builder.Connect(scene_graph.get_query_output_port(), lidar.GetInputPort("query"))
    return lidar
