"""Longitudinal and lateral forces on a planar vehicle body (a MultibodyPlant body on a PlanarJoint).

The actuator: the commanded longitudinal acceleration is clipped to the drive / brake limits and
to the friction limit mu*g (ABS and traction control aim at the available grip), delayed by a
dead time, then passed through a first-order lag. Steering has a first-order lag too.

The tyres: a bicycle model whose axle lateral forces oppose the axle's lateral slip velocity,
F = -C * v_slip with C = m / (2 * tau_slip), saturated at mu times the axle load. This is the
linear-tyre bicycle model written in slip velocity instead of slip angle (alpha ~ v_slip / u), so
that it stays well posed down to standstill.

With dead time t_d, lag tau and deceleration a = min(mu*g, a_max), braking from speed v travels
v*t_d + v*tau - a*tau^2/2 + v^2/(2a) (exact when the stop takes much longer than tau).
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

GRAVITY = 9.81


@dc.dataclass
class VehicleDynamicsConfig:
    wheelbase_m: float = 0.4
    cg_to_front_axle_m: float = 0.2
    max_accel_mps2: float = 1.5
    # A small delivery robot brakes at about 2.5 m/s^2 (seed 003 table 8: 0.8-1.3 m from 2-2.5 m/s).
    max_decel_mps2: float = 2.5
    # Time from a command to the start of the actuator's response.
    dead_time_s: float = 0.1
    # First-order lag of the longitudinal actuator.
    lag_time_constant_s: float = 0.05
    max_steer_deg: float = 30.0
    steer_time_constant_s: float = 0.05
    # Relaxation time of the tyres' lateral slip velocity, sets the cornering stiffness.
    lateral_slip_time_constant_s: float = 0.05
    # Update period of the actuator's discrete state (dead-time buffer and lags); 0: the plant's
    # time step (so simulation.plant_time_step_s sets the rate of the whole vehicle model).
    actuator_period_s: float = 0.0


def braking_decel(config: VehicleDynamicsConfig, mu: float) -> float:
    """The deceleration full braking reaches: the brakes' limit or the tyres' (mu g), the lower."""
    return min(mu * GRAVITY, config.max_decel_mps2)


def stopping_distance(v: float, config: VehicleDynamicsConfig, mu: float) -> float:
    """Travel from a full-brake command at speed v to standstill (see module docstring)."""
    a = braking_decel(config, mu)
    tau = config.lag_time_constant_s
    return v * config.dead_time_s + v * tau - 0.5 * a * tau**2 + v**2 / (2 * a)


class VehicleForces(LeafSystem):
    """Computes PlanarJoint generalized forces [f_x, f_y, tau_z] (world frame) for one vehicle.

    Inputs: ``command`` [accel_mps2, steer_rad]; ``state`` [x, y, yaw, vx, vy, yaw_rate] (the
    plant's state output for this vehicle's model instance).
    Outputs: ``generalized_force`` [f_x, f_y, tau_z]; ``actuator`` [accel_applied, steer_applied].
    """

    # Below this speed the brake force fades linearly so that it holds the vehicle at rest
    # instead of reversing it.
    _BRAKE_HOLD_SPEED = 0.02

    def __init__(
        self,
        config: VehicleDynamicsConfig,
        mass_kg: float,
        mu: float,
        name: str = "vehicle",
        plant_time_step_s: float = 0.001,
    ):
        super().__init__()
        self.set_name(f"{name}_forces")
        self._config = config
        self._mass = float(mass_kg)
        self._mu = float(mu)
        self._l_f = config.cg_to_front_axle_m
        self._l_r = config.wheelbase_m - config.cg_to_front_axle_m
        dt = config.actuator_period_s if config.actuator_period_s > 0 else plant_time_step_s
        self._period = dt
        self._n_delay = int(round(config.dead_time_s / dt))
        self._alpha = 1.0 - math.exp(-dt / config.lag_time_constant_s)
        self._beta = 1.0 - math.exp(-dt / config.steer_time_constant_s)
        self._accel_limits = (-min(config.max_decel_mps2, mu * GRAVITY), min(config.max_accel_mps2, mu * GRAVITY))
        self._max_steer = math.radians(config.max_steer_deg)
        self._cornering = self._mass / (2.0 * config.lateral_slip_time_constant_s)
        g = GRAVITY
        L = config.wheelbase_m
        self._axle_force_limit = (mu * self._mass * g * self._l_r / L, mu * self._mass * g * self._l_f / L)

        self._command = self.DeclareVectorInputPort("command", 2)
        self._state = self.DeclareVectorInputPort("state", 6)
        # Discrete state: [dead-time buffer (n_delay), accel_applied, steer_applied].
        self._xd = self.DeclareDiscreteState(self._n_delay + 2)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareVectorOutputPort(
            "generalized_force",
            3,
            self._calc_force,
            prerequisites_of_calc={self.xd_ticket(), self.input_port_ticket(self._state.get_index())},
        )
        self.DeclareVectorOutputPort("actuator", 2, self._calc_actuator, prerequisites_of_calc={self.xd_ticket()})

    @property
    def config(self) -> VehicleDynamicsConfig:
        return self._config

    @property
    def period_s(self) -> float:
        """Update period of the actuator state."""
        return self._period

    def set_initial_actuator(self, context, accel_mps2: float = 0.0, steer_rad: float = 0.0) -> None:
        """Starts the actuator in steady state at the given command (e.g. cruising)."""
        x = np.full(self._n_delay + 2, accel_mps2)
        x[-1] = steer_rad
        context.get_mutable_discrete_state(self._xd).SetFromVector(x)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value()
        accel_cmd, steer_cmd = self._command.Eval(context)
        lo, hi = self._accel_limits
        target = min(max(accel_cmd, lo), hi)
        n = self._n_delay
        out = x.copy()
        if n > 0:
            delayed = x[0]
            out[: n - 1] = x[1:n]
            out[n - 1] = target
        else:
            delayed = target
        out[n] = x[n] + self._alpha * (delayed - x[n])
        steer_target = min(max(steer_cmd, -self._max_steer), self._max_steer)
        out[n + 1] = x[n + 1] + self._beta * (steer_target - x[n + 1])
        discrete_state.get_mutable_vector(self._xd).SetFromVector(out)

    def _calc_actuator(self, context, output: BasicVector):
        x = context.get_discrete_state(self._xd).get_value()
        output.SetFromVector(x[-2:])

    def _calc_force(self, context, output: BasicVector):
        x = context.get_discrete_state(self._xd).get_value()
        accel, steer = x[-2], x[-1]
        _, _, yaw, vx, vy, wz = self._state.Eval(context)
        c, s = math.cos(yaw), math.sin(yaw)
        u = c * vx + s * vy  # forward speed
        v_lat = -s * vx + c * vy  # lateral speed of the body origin
        m = self._mass
        if accel >= 0.0:
            f_long = m * accel
        else:
            f_long = m * accel * min(max(u / self._BRAKE_HOLD_SPEED, -1.0), 1.0)
        cd, sd = math.cos(steer), math.sin(steer)
        v_front = -u * sd + (v_lat + self._l_f * wz) * cd  # lateral slip of the front wheel
        v_rear = v_lat - self._l_r * wz
        lim_f, lim_r = self._axle_force_limit
        f_front = min(max(-self._cornering * v_front, -lim_f), lim_f)
        f_rear = min(max(-self._cornering * v_rear, -lim_r), lim_r)
        fx_b = f_long - f_front * sd
        fy_b = f_front * cd + f_rear
        tau = self._l_f * f_front * cd - self._l_r * f_rear
        output.SetFromVector([c * fx_b - s * fy_b, s * fx_b + c * fy_b, tau])
