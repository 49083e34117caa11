"""A strapdown IMU: specific force and angular rate of a vehicle body, with a noise model.

True signals come from the plant's kinematics through Drake's own ``Accelerometer`` and
``Gyroscope`` (compiled; ``add_imu`` adds them at the mount): f_I = R_WI^T (a_WI - g_W) with the
body's spatial acceleration shifted to the mount point, omega_I = R_WI^T omega_WB. At rest the
accelerometer reads -g, i.e. +G (9.80665 m/s^2) along the body z axis.

Noise per axis, at the sample period dt: white noise sigma = N / sqrt(dt) from the noise density
N (ARW for gyros, VRW for accelerometers); a turn-on bias drawn once; a bias random walk with
density K (sigma K sqrt(dt) per sample); an optional scale-factor error; saturation. Presets
follow seed 002 tables 1-2 and seed 000 §3.2. All randomness from the scenario seed.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import Accelerometer, Gyroscope

from lbdrake.errors import ScenarioError
from lbdrake.sensors.lidar import MountConfig

G = 9.80665
_DEG_H = math.pi / 180.0 / 3600.0  # deg/h -> rad/s
_DEG_SQRT_H = math.pi / 180.0 / 60.0  # deg/sqrt(h) -> rad/sqrt(s)
_MPS_SQRT_H = 1.0 / 60.0  # m/s/sqrt(h) -> m/s/sqrt(s)
_UG = 1e-6 * G  # micro-g -> m/s^2


@dc.dataclass(frozen=True)
class ImuGrade:
    name: str
    gyro_noise_density: float  # rad/s/sqrt(Hz)  (angle random walk)
    accel_noise_density: float  # m/s^2/sqrt(Hz)  (velocity random walk)
    gyro_bias_sigma: float  # rad/s, turn-on and bias-instability scale
    accel_bias_sigma: float  # m/s^2
    gyro_bias_random_walk: float  # rad/s^2/sqrt(Hz)
    accel_bias_random_walk: float  # m/s^3/sqrt(Hz)
    source: str


def _grade(name, arw_deg_sqrt_h, vrw_mps_sqrt_h, gyro_bi_deg_h, accel_bi_ug, source, tau_s=300.0):
    # Bias instability read as the 1-sigma bias; its random walk chosen so that the walk reaches
    # that size over tau_s (a common approximation when only bias instability is given).
    gb, ab = gyro_bi_deg_h * _DEG_H, accel_bi_ug * _UG
    return ImuGrade(
        name,
        arw_deg_sqrt_h * _DEG_SQRT_H,
        vrw_mps_sqrt_h * _MPS_SQRT_H,
        gb,
        ab,
        gb / math.sqrt(tau_s),
        ab / math.sqrt(tau_s),
        source,
    )


IMU_GRADES = {
    "navigation": _grade(
        "navigation",
        0.0015,
        0.0004,
        0.002,
        10.0,
        "seed 002 table 1, iMAR iNAV-RQH-10018 (upper bounds taken as values)",
    ),
    "tactical": _grade("tactical", 0.06, 0.025, 0.8, 12.0, "seed 002 table 2, NovAtel PwrPak7D-E2"),
    "consumer": _grade(
        "consumer",
        0.3,
        0.1,
        2.0,
        200.0,
        "seed 000 §3.2 (WHEELTEC N300: 2 deg/h fused gyro bias stability); ARW, VRW "
        "and accelerometer bias are typical consumer-MEMS datasheet values",
    ),
}


@dc.dataclass
class ImuConfig:
    grade: str = "tactical"
    rate_hz: float = 200.0
    mount: MountConfig = dc.field(default_factory=lambda: MountConfig(xyz=[0.0, 0.0, 0.2], rpy_deg=[0.0, 0.0, 0.0]))
    # Multiply the grade's noise (0 gives an ideal IMU).
    noise_scale: float = 1.0
    turn_on_bias: bool = True
    bias_random_walk: bool = True
    scale_factor_ppm: float = 0.0
    gyro_range_dps: float = 450.0
    accel_range_g: float = 8.0

    def validate(self, prefix: str) -> None:
        if self.grade not in IMU_GRADES:
            raise ScenarioError(
                f"field '{prefix}.grade': unknown IMU grade '{self.grade}' (one of {', '.join(IMU_GRADES)})"
            )
        if not 100.0 <= self.rate_hz <= 1000.0:
            raise ScenarioError(f"field '{prefix}.rate_hz': {self.rate_hz} Hz is outside 100-1000 Hz")
        # Written as `not (v >= 0)`: NaN fails too.
        if not (math.isfinite(self.noise_scale) and self.noise_scale >= 0):
            raise ScenarioError(f"field '{prefix}.noise_scale': must be >= 0, got {self.noise_scale!r}")
        for name in ("gyro_range_dps", "accel_range_g"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0, got {getattr(self, name)!r}")
        if not math.isfinite(self.scale_factor_ppm):
            raise ScenarioError(
                f"field '{prefix}.scale_factor_ppm': must be a finite number, got {self.scale_factor_ppm!r}"
            )
        m = self.mount
        if len(m.xyz) != 3 or len(m.rpy_deg) != 3 or not all(map(math.isfinite, [*m.xyz, *m.rpy_deg])):
            raise ScenarioError(f"field '{prefix}.mount': xyz and rpy_deg need three finite numbers each")

    @property
    def spec(self) -> ImuGrade:
        return IMU_GRADES[self.grade]


class Imu(LeafSystem):
    """Inputs ``specific_force`` [f_x, f_y, f_z] and ``angular_velocity`` [w_x, w_y, w_z]: the
    true signals in the IMU frame (``add_imu`` connects Drake's ``Accelerometer`` and
    ``Gyroscope`` at the mount). Output ``measurement`` [f_x, f_y, f_z, w_x, w_y, w_z, stamp],
    sampled at the rate with the errors and held between samples; ``true_measurement`` the same
    without errors."""

    def __init__(self, config: ImuConfig, seed: int, index: int = 0, name: str = "imu"):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._dt = 1.0 / config.rate_hz
        self._seed, self._index = int(seed), int(index)
        spec, k = config.spec, config.noise_scale
        self._white = k * np.array([spec.accel_noise_density] * 3 + [spec.gyro_noise_density] * 3) / math.sqrt(self._dt)
        self._rw = (
            k
            * np.array([spec.accel_bias_random_walk] * 3 + [spec.gyro_bias_random_walk] * 3)
            * math.sqrt(self._dt)
            * (1.0 if config.bias_random_walk else 0.0)
        )
        self._bias0 = (
            k
            * np.array([spec.accel_bias_sigma] * 3 + [spec.gyro_bias_sigma] * 3)
            * (1.0 if config.turn_on_bias else 0.0)
        )
        self._limit = np.array([config.accel_range_g * G] * 3 + [math.radians(config.gyro_range_dps)] * 3)
        self._specific_force = self.DeclareVectorInputPort("specific_force", 3)
        self._angular_velocity = self.DeclareVectorInputPort("angular_velocity", 3)
        # Discrete state: [measurement (6), stamp, bias (6), true (6), sample count].
        self._xd = self.DeclareDiscreteState(
            np.concatenate([[0.0, 0.0, G, 0, 0, 0, -1.0], np.full(6, np.nan), [0.0, 0.0, G, 0, 0, 0], [0.0]])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareVectorOutputPort(
            "measurement",
            7,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._xd).value()[:7]),
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareVectorOutputPort(
            "true_measurement",
            6,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._xd).value()[13:19]),
            prerequisites_of_calc={self.xd_ticket()},
        )

    @property
    def period_s(self) -> float:
        return self._dt

    def true_signals(self, context) -> np.ndarray:
        return np.concatenate([self._specific_force.Eval(context), self._angular_velocity.Eval(context)])

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value()
        n = int(x[19])
        rng = np.random.default_rng([self._seed, 7919 + self._index, n])
        bias = x[7:13]
        if np.isnan(bias[0]):
            bias = self._bias0 * np.random.default_rng([self._seed, 7919 + self._index, 1 << 30]).standard_normal(6)
        bias = bias + self._rw * rng.standard_normal(6)
        true = self.true_signals(context)
        meas = true * (1.0 + 1e-6 * self._config.scale_factor_ppm) + bias + self._white * rng.standard_normal(6)
        meas = np.clip(meas, -self._limit, self._limit)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            np.concatenate([meas, [context.get_time()], bias, true, [n + 1]])
        )


def add_imu(builder, plant, config: ImuConfig, body, seed: int = 0, index: int = 0) -> Imu:
    """Adds an ``Imu`` on ``body`` (at ``config.mount``) to any diagram with a MultibodyPlant,
    fed by Drake's ``Accelerometer`` (gravity G, so that at rest it reads -g) and ``Gyroscope``
    at the mount, which read the plant's body poses, velocities and accelerations; output
    ``measurement``."""
    # The true signals in Drake's compiled sensors: reading the plant's per-body ports into
    # Python (a list of every body's pose, velocity and acceleration) cost ~120 us a sample.
    name = "imu" if index == 0 else f"imu_{index}"
    X_BI = config.mount.transform()
    accelerometer = builder.AddNamedSystem(f"{name}_accelerometer", Accelerometer(body, X_BI, [0.0, 0.0, -G]))
    gyroscope = builder.AddNamedSystem(f"{name}_gyroscope", Gyroscope(body, X_BI))
    imu = builder.AddSystem(Imu(config, seed=seed, index=index, name=name))
    for port in ("body_poses", "body_spatial_velocities", "body_spatial_accelerations"):
        builder.Connect(plant.GetOutputPort(port), accelerometer.GetInputPort(port))
    for port in ("body_poses", "body_spatial_velocities"):
        builder.Connect(plant.GetOutputPort(port), gyroscope.GetInputPort(port))
    builder.Connect(accelerometer.get_measurement_output_port(), imu.GetInputPort("specific_force"))
    builder.Connect(gyroscope.get_measurement_output_port(), imu.GetInputPort("angular_velocity"))
    return imu
