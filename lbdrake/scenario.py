"""Scenarios as data: typed configs loaded from ``diagrams/*.yaml`` (Drake's hardware_sim pattern).

A scenario file holds named scenarios at its root::

    condition_1:
      policy: onboard
      ego: {start_s_m: -1.0}

``load_scenario(file, name, overrides)`` checks every key and value against the dataclasses
below (so that a mistake names the file, the scenario and the field), loads them with
``pydrake.common.yaml.yaml_load_typed`` and validates the values before anything is built: every
number finite; speeds, vehicle dynamics, time steps, rates, lidar ray counts and image sizes within
a physical range or what can be simulated (the message gives the range or the estimate); model
files parsed; start poses clear.
``dump_scenario(scenario, name)`` writes a resolved scenario back as such a file (with
``yaml_dump_typed``), which ``load_scenario`` loads to an equal Scenario.

This module is the loader: it imports every block's config; no config imports it.
"""

import copy
import dataclasses as dc
import difflib
import functools
import logging
import math
import re
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from lbdrake.comms.v2i_link import V2iConfig
from lbdrake.control.collision_aware_controller import ControllerConfig
from lbdrake.control.path import Path as Path_  # the rover path (Path is pathlib's here)
from lbdrake.control.policy import Policy
from lbdrake.errors import ScenarioError  # noqa: F401  (re-exported: lbdrake.scenario.ScenarioError)
from lbdrake.estimation.ekf import EkfConfig
from lbdrake.estimation.scan_matcher import ScanMatcherConfig

# The policies (onboard, onboard_cautious, connected, connected_cautious) are decoded in
# lbdrake/control/policy.py.
# The perception sources and localizations are defined by the stages that build them.
from lbdrake.estimation.stages import LOCALIZATIONS  # noqa: E402
from lbdrake.faults.injection import NEEDS
from lbdrake.faults.timeline import FaultConfig
from lbdrake.mapping.prior_map import PriorMapConfig
from lbdrake.paths import absolute_model_uri, add_package_path, resolve_model_uri, resolve_scenario_file

# InfrastructureCameraConfig is re-exported (lbdrake.scenario.InfrastructureCameraConfig).
from lbdrake.perception.camera_detector import InfrastructureCameraConfig
from lbdrake.perception.obstacle_detector import ObstacleDetectorConfig
from lbdrake.perception.occlusion_monitor import ApproachConfig
from lbdrake.perception.oracle import OracleConfig
from lbdrake.perception.stages import PERCEPTION_SOURCES  # noqa: E402
from lbdrake.sensors.gnss import GnssConfig
from lbdrake.sensors.imu import ImuConfig
from lbdrake.sensors.infrastructure_camera import check_sees_junction
from lbdrake.sensors.lidar import LidarConfig
from lbdrake.sensors.stereo_camera import StereoCameraConfig
from lbdrake.vehicle.path_driver import SpeedProfile
from lbdrake.vehicle.vehicle_forces import GRAVITY, VehicleDynamicsConfig, braking_decel, stopping_distance
from lbdrake.worlds.junction import GENERATED_WORLD, JunctionConfig, generate, world_file


def _rover_dynamics() -> VehicleDynamicsConfig:
    return VehicleDynamicsConfig()


def _rc_car_dynamics() -> VehicleDynamicsConfig:
    # A hobby RC car: short wheelbase, strong motor, no real braking need (it never brakes here).
    return VehicleDynamicsConfig(
        wheelbase_m=0.3,
        cg_to_front_axle_m=0.15,
        max_accel_mps2=4.0,
        max_decel_mps2=4.0,
        dead_time_s=0.02,
        lag_time_constant_s=0.05,
    )


@dc.dataclass
class EgoConfig:
    """The rover under test. ``start_s_m`` is the arc length of its front along ``path``;
    the blind-corner paths start at the corner line, so a negative value is the distance before it."""

    name: str = "rover"
    model: str = "package://lbdrake/rover.sdf"
    path: list[list[float]] = dc.field(default_factory=lambda: [[0.0, 0.0], [5.5, 0.0]])
    start_s_m: float = -1.0
    cruise_speed_mps: float = 1.2
    # The rover's lidars; the first is the one onboard perception uses. Seed 003: one VLP-16
    # on the top mount.
    lidars: list[LidarConfig] = dc.field(default_factory=lambda: [LidarConfig()])
    # Seed 003's Pixhawk-class IMU inside the chassis: tactical MEMS by default.
    imu: ImuConfig = dc.field(default_factory=ImuConfig)
    # Seed 000's binocular camera (D455); used by perception_source: sensors.
    stereo: StereoCameraConfig = dc.field(default_factory=StereoCameraConfig)
    dynamics: VehicleDynamicsConfig = dc.field(default_factory=_rover_dynamics)


@dc.dataclass
class AgentConfig:
    """A vehicle that drives its own path at a set speed, unaware of the rover (the RC car)."""

    name: str = "rc_car"
    model: str = "package://lbdrake/rc_car.sdf"
    path: list[list[float]] = dc.field(default_factory=lambda: [[1.75, 0.75], [1.75, -12.0]])
    start_s_m: float = -4.5
    # Seed 003 table 1: global baseline 2.975 ± 0.681 m/s.
    speed_mps: float = 2.975
    # On a generated junction: the cross arm it comes down ("hidden" or "opposite"), which sets
    # its path; empty: ``path`` as given.
    arm: str = ""
    # How it drives its path: constant (at speed from the start), from_rest, or stop_and_go.
    profile: SpeedProfile = dc.field(default_factory=SpeedProfile)
    foam_block: bool = False
    dynamics: VehicleDynamicsConfig = dc.field(default_factory=_rc_car_dynamics)


@dc.dataclass
class StaticObjectConfig:
    """A model welded to the world at ``pose`` = [x, y, yaw_deg] (e.g. a parked car as occluder)."""

    name: str = "parked_car"
    model: str = "package://lbdrake/parked_car.sdf"
    pose: list[float] = dc.field(default_factory=lambda: [-3.0, -1.5, 0.0])


@dc.dataclass
class SimulationConfig:
    duration_s: float = 10.0
    # Discrete MultibodyPlant step; vehicle actuators update at their own period.
    plant_time_step_s: float = 0.001
    # End the run early once the rover has stood still this long (and nothing moves near it).
    end_after_standstill_s: float = 1.0
    # End the run once the rover's rear is through every hidden approach's lane (sweeps).
    end_when_junction_cleared: bool = False
    # End it when the rover has stood this long held by caution alone (nothing can vouch for
    # the hidden lane, so it would wait for ever); <= 0: never.
    end_after_caution_standstill_s: float = 3.0
    # Rate of the time series written to disk.
    log_rate_hz: float = 50.0
    # With oracle perception on ground truth nothing reads the lidar; it is then simulated only
    # when shown in Meshcat, unless this is set (e.g. to export its scan port).
    always_simulate_lidar: bool = False


@dc.dataclass
class VisualizationConfig:
    # Rate of the Meshcat recording frames.
    publish_rate_hz: float = 30.0
    show_paths: bool = True
    show_perceived: bool = True
    show_lidar: bool = True
    show_stereo: bool = True
    # Record every n-th lidar scan into the replay (the live view shows them all).
    lidar_replay_every: int = 3


@dc.dataclass
class Scenario:
    # An SDFormat world (package://lbdrake/..., or a path relative to the scenario file), or
    # "junction": the world generated from ``junction`` (lbdrake/worlds/junction.py). With a
    # generated world the rover's path, the hidden approaches, the pole camera's pose and grid
    # follow the junction unless the scenario sets them, and an agent may name its ``arm``.
    world: str = "package://lbdrake/blind_corner.sdf"
    # A user's own model packages: NAME -> folder (relative to the scenario file), so that
    # package://NAME/... resolves for the world, vehicles and objects (as --package-path does).
    package_paths: dict[str, str] = dc.field(default_factory=dict)
    junction: JunctionConfig = dc.field(default_factory=JunctionConfig)
    # Tyre-road friction coefficient: dry 0.85, wet 0.5.
    friction_mu: float = 0.85
    seed: int = 0
    policy: str = "onboard"
    perception_source: str = "oracle"
    localization: str = "ground_truth"
    simulation: SimulationConfig = dc.field(default_factory=SimulationConfig)
    ego: EgoConfig = dc.field(default_factory=EgoConfig)
    agents: list[AgentConfig] = dc.field(default_factory=lambda: [AgentConfig()])
    static_objects: list[StaticObjectConfig] = dc.field(default_factory=list)
    infrastructure_camera: InfrastructureCameraConfig = dc.field(default_factory=InfrastructureCameraConfig)
    v2i: V2iConfig = dc.field(default_factory=V2iConfig)
    # Hidden approaches the rover knows from its map (for occlusion-aware caution).
    occlusion_approaches: list[ApproachConfig] = dc.field(default_factory=list)
    oracle: OracleConfig = dc.field(default_factory=OracleConfig)
    obstacle_detector: ObstacleDetectorConfig = dc.field(default_factory=ObstacleDetectorConfig)
    # Lidar reflectivity per geometry: glob over scoped geometry or frame names -> rho in [0, 1];
    # a geometry takes the first pattern that matches it, else default_reflectivity. A mapping
    # in a scenario file or a --set updates this one, and the patterns it writes are searched
    # first, in the order written (a later --set before an earlier one): a pattern you write
    # wins over the defaults. A default pattern cannot be removed, only set to another value.
    surface_reflectivity: dict[str, float] = dc.field(
        default_factory=lambda: {"*rc_car*": 0.8, "*far_wall*": 0.6, "*camera_pole*": 0.3}
    )
    default_reflectivity: float = 0.5
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    gnss: GnssConfig = dc.field(default_factory=GnssConfig)
    prior_map: PriorMapConfig = dc.field(default_factory=PriorMapConfig)
    scan_matcher: ScanMatcherConfig = dc.field(default_factory=ScanMatcherConfig)
    ekf: EkfConfig = dc.field(default_factory=EkfConfig)
    visualization: VisualizationConfig = dc.field(default_factory=VisualizationConfig)
    # Faults in time windows (lbdrake/faults/timeline.py): [{target, kind, start_s, end_s}].
    faults: list[FaultConfig] = dc.field(default_factory=list)


# --------------------------------------------------------------------------------------------
# Numbers as users write them. PyYAML follows YAML 1.1, where an exponent needs a dot and a sign
# (``1.0e+9``) and ``1e-3``, ``1.0e9`` or ``0.85e0`` are strings; YAML 1.2 and Drake's loader read
# them as numbers, so the raw-YAML check below must too.


class _Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader that also reads YAML 1.2's floats."""


# Appended after YAML 1.1's own resolvers: an integer still reads as an int (it has neither a
# dot nor an exponent), everything YAML 1.1 already reads is unchanged.
_Yaml12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|[0-9]+[eE][-+]?[0-9]+)$"),
    list("-+0123456789."),
)


def load_yaml(text: str):
    """YAML text as the scenario loader reads it (YAML 1.2 numbers); raises yaml.YAMLError."""
    return yaml.load(text, Loader=_Yaml12Loader)


# --------------------------------------------------------------------------------------------
# Schema check of raw YAML: names the field, before yaml_load_typed sees the data.


def _type_name(tp) -> str:
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _check_node(value, tp, path: str) -> None:
    origin = typing.get_origin(tp)
    if dc.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"field '{path}': expected a mapping of {tp.__name__} fields, got {value!r}")
        hints = typing.get_type_hints(tp)
        for key, sub in value.items():
            sub_path = f"{path}.{key}" if path else str(key)
            if key not in hints:
                close = difflib.get_close_matches(str(key), list(hints), n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise ScenarioError(f"unknown field '{sub_path}'{hint}")
            _check_node(sub, hints[key], sub_path)
        return
    if origin is dict:
        _check_mapping(value, tp, path)
        return
    if origin is list:
        (item_tp,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"field '{path}': expected a list, got {value!r}")
        for i, item in enumerate(value):
            _check_node(item, item_tp, f"{path}[{i}]")
        return
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif tp is str:
        ok = isinstance(value, str)
    else:  # pragma: no cover - every schema type is listed above
        raise TypeError(f"unsupported schema type {tp} at {path}")
    if not ok:
        raise ScenarioError(f"field '{path}': expected {_type_name(tp)}, got {value!r}")


def _check_mapping(value, tp, path: str) -> None:
    """A ``dict[str, T]`` field (surface_reflectivity: glob pattern -> number)."""
    key_tp, item_tp = typing.get_args(tp)
    if not isinstance(value, dict):
        raise ScenarioError(
            f"field '{path}': expected a mapping (key: {_type_name(key_tp)}, value: "
            f"{_type_name(item_tp)}), got {value!r}"
        )
    for key, item in value.items():
        if not isinstance(key, key_tp):
            raise ScenarioError(f"field '{path}': key {key!r} is not {_type_name(key_tp)}")
        _check_node(item, item_tp, f"{path}.{key}")


def _written_patterns_first(loaded: Scenario, written: dict) -> Scenario:
    """Drake's loader updates a mapping in place and appends new keys after the old ones; since
    the first matching reflectivity pattern wins, the patterns just written move to the front."""
    patterns = written.get("surface_reflectivity")
    if not patterns:
        return loaded
    table = loaded.surface_reflectivity
    ordered = {key: table[key] for key in patterns}
    ordered.update((key, rho) for key, rho in table.items() if key not in ordered)
    return dc.replace(loaded, surface_reflectivity=ordered)


def _expand_dotted(data: dict, base: Scenario) -> dict:
    """Turns ``{'ego.cruise_speed_mps': 2}`` and ``{'agents[0].speed_mps': 3}`` into nested YAML
    mappings. A list element is rewritten in full, starting from its current value."""
    out: dict = {}
    for key, value in data.items():
        if not isinstance(key, str) or ("." not in key and "[" not in key):
            out[key] = value
            continue
        parts = key.replace("]", "").replace("[", ".").split(".")
        node, current = out, base
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if part.isdigit():
                raise ScenarioError(f"field '{key}': a list index must follow a list field")
            nxt = parts[i + 1] if not last else None
            if last:
                node[part] = value
            elif nxt is not None and nxt.isdigit():
                items = getattr(current, part, None)
                idx = int(nxt)
                if not isinstance(items, list) or idx >= len(items):
                    raise ScenarioError(f"field '{key}': no element {idx} in '{part}'")
                lst = node.setdefault(part, [dc.asdict(x) for x in items])
                elem = lst[idx]
                rest = ".".join(parts[i + 2 :])
                if not rest:
                    lst[idx] = value
                else:
                    sub = _expand_dotted({rest: value}, items[idx])
                    _deep_merge(elem, sub)
                break
            else:
                node = node.setdefault(part, {})
                current = getattr(current, part, None)
    return out


def _deep_merge(dst: dict, src: dict) -> None:
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _deep_merge(dst[k], v)
        else:
            dst[k] = v


# --------------------------------------------------------------------------------------------
# Value checks after loading.


def _positive(path: str, v) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise ScenarioError(f"field '{path}': must be > 0, got {v!r}")


def _non_negative(path: str, v) -> None:
    if not (math.isfinite(v) and v >= 0):
        raise ScenarioError(f"field '{path}': must be >= 0, got {v!r}")


# Physical ranges. The rovers, RC cars and small cars of these scenarios drive at a few m/s; 30
# m/s (108 km/h) is beyond every one of them (and the controller's look-ahead grows with it).
MAX_SPEED_MPS = 30.0
# Nothing simulated here runs faster (the IMU: 1 kHz at most); every rate is a periodic event.
MAX_RATE_HZ = 1000.0
MAX_DURATION_S = 3600.0
# At every control step the controller samples its path every 2 cm over the stopping distance
# from cruise and over cruise speed x horizon, and predicts every prediction_step_s over the
# horizon; beyond these a step would take seconds (or the memory of the machine).
MAX_LOOKAHEAD_M = 1000.0
MAX_PREDICTION_STEPS = 1000


def _numbers(node, path: str):
    """(dotted field path, value) of every float in a config tree, e.g.
    ('ego.lidars[0].rotation_rate_hz', 10.0)."""
    if dc.is_dataclass(node):
        for f in dc.fields(node):
            yield from _numbers(getattr(node, f.name), f"{path}.{f.name}" if path else f.name)
    elif isinstance(node, list):
        for i, item in enumerate(node):
            yield from _numbers(item, f"{path}[{i}]")
    elif isinstance(node, dict):
        for key, item in node.items():
            yield from _numbers(item, f"{path}.{key}")
    elif isinstance(node, float):
        yield path, node


def _check_numbers(s: Scenario) -> None:
    """Every number is finite (no scenario field documents NaN or an infinity as a value, and a
    check like ``v < 0`` lets NaN through), and every rate at most MAX_RATE_HZ. A lidar's
    rotation rate is bounded by its ray budget instead (``LidarConfig.validate``)."""
    for path, v in _numbers(s, ""):
        if not math.isfinite(v):
            raise ScenarioError(f"field '{path}': must be a finite number, got {v!r}")
        if path.endswith("rate_hz") and not path.endswith("rotation_rate_hz") and v > MAX_RATE_HZ:
            raise ScenarioError(
                f"field '{path}': {v:g} Hz is beyond {MAX_RATE_HZ:g} Hz (nothing simulated here runs "
                f"faster; every rate is a periodic event of the simulation)"
            )


def _model_exists(path: str, uri: str, kind: str = "vehicle") -> None:
    """The file exists and parses as one model: a vehicle or object (``kind`` "vehicle") has its
    "body" link, a world (``kind`` "world") has none (that is a vehicle's, not a world's)."""
    try:
        file = resolve_model_uri(uri)
    except FileNotFoundError as e:
        raise ScenarioError(f"field '{path}': {e}") from None
    problem = _model_problem(str(file), file.stat().st_mtime_ns, kind)
    if problem:
        raise ScenarioError(f"field '{path}': {uri}: {problem}")


@functools.lru_cache(maxsize=64)
def _model_problem(file: str, mtime_ns: int, kind: str) -> str | None:
    """Why Drake cannot load the model file as a ``kind`` (its first line), or None. Cached per
    file version."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from lbdrake.paths import add_lbdrake_package

    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    add_lbdrake_package(parser.package_map())
    try:
        instances = parser.AddModels(file)
    except Exception as e:  # Drake raises RuntimeError with a long message
        return "not a loadable SDFormat/URDF model (" + (str(e).strip().splitlines() or ["?"])[0][:200] + ")"
    if len(instances) != 1:
        return f"holds {len(instances)} models, expected one"
    has_body = plant.HasBodyNamed("body", instances[0])
    if kind == "vehicle" and not has_body:
        return 'has no link named "body" (is it a world, not a vehicle or object model?)'
    if kind == "world" and has_body:
        return 'has a link named "body": a vehicle or object model, not a world'
    return None


def _check_path(path: str, pts) -> None:
    if len(pts) < 2 or any(len(p) != 2 for p in pts):
        raise ScenarioError(f"field '{path}': needs at least two [x, y] points")
    for a, b in zip(pts, pts[1:]):
        if math.dist(a, b) < 1e-6:
            raise ScenarioError(f"field '{path}': repeated point {a}")


# Upper ends of a vehicle's dynamics: (limit, unit and why).
_DYNAMICS_LIMITS = {
    "wheelbase_m": (20.0, "m (longer than an articulated bus)"),
    "cg_to_front_axle_m": (20.0, "m (longer than an articulated bus)"),
    "max_accel_mps2": (2 * GRAVITY, "m/s^2 (tyres give at most mu g, and mu <= 2)"),
    "max_decel_mps2": (2 * GRAVITY, "m/s^2 (tyres give at most mu g, and mu <= 2)"),
    "max_steer_deg": (80.0, "deg (beyond any steering lock)"),
    "dead_time_s": (5.0, "s"),
    "lag_time_constant_s": (5.0, "s"),
    "steer_time_constant_s": (5.0, "s"),
    "lateral_slip_time_constant_s": (5.0, "s"),
}


def _actuator_periods(path: str, d: VehicleDynamicsConfig) -> list[tuple[float, str]]:
    """What a vehicle's actuator update must resolve: its lags and its dead time (a whole number
    of updates), as (seconds, field)."""
    periods = [
        (d.lag_time_constant_s, f"{path}.lag_time_constant_s"),
        (d.steer_time_constant_s, f"{path}.steer_time_constant_s"),
    ]
    if d.dead_time_s > 0:
        periods.append((d.dead_time_s, f"{path}.dead_time_s"))
    return periods


def _check_dynamics(path: str, d: VehicleDynamicsConfig) -> None:
    for f in dc.fields(d):
        v = getattr(d, f.name)
        if f.name in ("dead_time_s", "actuator_period_s"):
            _non_negative(f"{path}.{f.name}", v)
        else:
            _positive(f"{path}.{f.name}", v)
        limit = _DYNAMICS_LIMITS.get(f.name)
        if limit and v > limit[0]:
            raise ScenarioError(f"field '{path}.{f.name}': must be at most {limit[0]:g} {limit[1]}, got {v!r}")
    if d.cg_to_front_axle_m >= d.wheelbase_m:
        raise ScenarioError(f"field '{path}.cg_to_front_axle_m': must be less than the wheelbase ({d.wheelbase_m} m)")
    shortest, what = min(_actuator_periods(path, d))
    if d.actuator_period_s > shortest:
        raise ScenarioError(
            f"field '{path}.actuator_period_s': {d.actuator_period_s:g} s is longer than "
            f"{what} ({shortest:g} s), which the actuator must resolve: at most {shortest:g} s"
        )


def _check_speed(path: str, v: float) -> None:
    if not 0 <= v <= MAX_SPEED_MPS:
        raise ScenarioError(
            f"field '{path}': must be in [0, {MAX_SPEED_MPS:g}] m/s ({MAX_SPEED_MPS * 3.6:g} km/h, "
            f"faster than any vehicle these scenarios model), got {v!r}"
        )


def _check_modes(s: Scenario) -> None:
    Policy.of(s.policy)
    if s.perception_source not in PERCEPTION_SOURCES:
        raise ScenarioError(
            f"field 'perception_source': unknown source '{s.perception_source}' "
            f"(one of {', '.join(PERCEPTION_SOURCES)})"
        )
    if s.localization not in LOCALIZATIONS:
        raise ScenarioError(
            f"field 'localization': unknown localization '{s.localization}' (one of {', '.join(LOCALIZATIONS)})"
        )


def _check_world(s: Scenario) -> None:
    _positive("friction_mu", s.friction_mu)
    if s.friction_mu > 2.0:
        raise ScenarioError(
            f"field 'friction_mu': {s.friction_mu} is not a tyre-road friction coefficient (expected 0 < mu <= 2)"
        )
    if s.seed < 0:
        raise ScenarioError(f"field 'seed': must be >= 0, got {s.seed}")
    if s.world == GENERATED_WORLD:
        s.junction.validate("junction")
    else:
        _model_exists("world", s.world, kind="world")
        for i, a in enumerate(s.agents):
            if a.arm:
                raise ScenarioError(f"field 'agents[{i}].arm': only for a generated world (world: junction)")


def _check_simulation(s: Scenario) -> None:
    _positive("simulation.duration_s", s.simulation.duration_s)
    if s.simulation.duration_s > MAX_DURATION_S:
        raise ScenarioError(
            f"field 'simulation.duration_s': must be at most {MAX_DURATION_S:g} s (an hour; these "
            f"scenarios last seconds), got {s.simulation.duration_s!r}"
        )
    _positive("simulation.plant_time_step_s", s.simulation.plant_time_step_s)
    _positive("simulation.end_after_standstill_s", s.simulation.end_after_standstill_s)
    _positive("simulation.log_rate_hz", s.simulation.log_rate_hz)
    _positive("visualization.publish_rate_hz", s.visualization.publish_rate_hz)


def _check_time_step(s: Scenario) -> None:
    """The plant steps at least as often as the fastest thing it must resolve: each vehicle's
    tyre slip (stepped explicitly), its actuator lags and dead time (when the actuator updates
    at the plant step), the controller's commands and the IMU's samples (when an IMU is used)."""
    periods = [(1.0 / s.controller.rate_hz, "the controller's period (1 / controller.rate_hz)")]
    if s.localization != "ground_truth":
        periods.append((1.0 / s.ego.imu.rate_hz, "the IMU's sample period (1 / ego.imu.rate_hz)"))
    for path, d in [
        ("ego.dynamics", s.ego.dynamics),
        *((f"agents[{i}].dynamics", a.dynamics) for i, a in enumerate(s.agents)),
    ]:
        periods.append((d.lateral_slip_time_constant_s, f"{path}.lateral_slip_time_constant_s"))
        if d.actuator_period_s == 0:
            periods += _actuator_periods(path, d)
    shortest, what = min(periods)
    dt = s.simulation.plant_time_step_s
    if dt > shortest * (1 + 1e-9):
        raise ScenarioError(
            f"field 'simulation.plant_time_step_s': {dt:g} s is longer than {what}, {shortest:g} s, "
            f"which the plant must resolve: at most {shortest:g} s"
        )


def _check_lookahead(s: Scenario) -> None:
    """What the controller computes at every step stays affordable (MAX_LOOKAHEAD_M,
    MAX_PREDICTION_STEPS): an estimate of its cost, before anything is built."""
    c, d, v = s.controller, s.ego.dynamics, s.ego.cruise_speed_mps
    stop = stopping_distance(v, d, s.friction_mu)
    if stop > MAX_LOOKAHEAD_M:
        field = "ego.dynamics.max_decel_mps2" if d.max_decel_mps2 == braking_decel(d, s.friction_mu) else "friction_mu"
        raise ScenarioError(
            f"field '{field}': the stopping distance from the cruise speed ({v:g} m/s) would be "
            f"{stop:.0f} m, beyond the controller's {MAX_LOOKAHEAD_M:g} m look-ahead (it samples its "
            f"path over that distance at every step)"
        )
    if v * c.horizon_s > MAX_LOOKAHEAD_M:
        raise ScenarioError(
            f"field 'controller.horizon_s': cruise speed x horizon = {v * c.horizon_s:.0f} m, beyond "
            f"the controller's {MAX_LOOKAHEAD_M:g} m look-ahead (it samples its path over it at "
            f"every step)"
        )
    steps = c.horizon_s / c.prediction_step_s
    if steps > MAX_PREDICTION_STEPS:
        raise ScenarioError(
            f"field 'controller.prediction_step_s': horizon_s / prediction_step_s = {steps:.0f} "
            f"prediction steps at every control step, at most {MAX_PREDICTION_STEPS}"
        )


def _check_localization(s: Scenario) -> None:
    s.ego.imu.validate("ego.imu")
    s.gnss.validate("gnss")
    s.prior_map.validate("prior_map")
    s.scan_matcher.validate("scan_matcher")
    s.ekf.validate("ekf", s.ego.imu.rate_hz)


def _check_ego(s: Scenario) -> None:
    _model_exists("ego.model", s.ego.model)
    _check_path("ego.path", s.ego.path)
    _check_speed("ego.cruise_speed_mps", s.ego.cruise_speed_mps)
    _check_dynamics("ego.dynamics", s.ego.dynamics)
    s.ego.stereo.validate("ego.stereo")


def _check_lidars(s: Scenario) -> None:
    if not s.ego.lidars:
        raise ScenarioError("field 'ego.lidars': the rover needs at least one lidar")
    names = set()
    for i, lidar in enumerate(s.ego.lidars):
        lidar.validate(prefix=f"ego.lidars[{i}]")
        if lidar.name in names:
            raise ScenarioError(f"field 'ego.lidars[{i}].name': duplicate name '{lidar.name}'")
        names.add(lidar.name)
    for pat, rho in s.surface_reflectivity.items():
        if not 0.0 <= rho <= 1.0:
            raise ScenarioError(f"field 'surface_reflectivity.{pat}': reflectivity must be in [0, 1]")
    if not 0.0 <= s.default_reflectivity <= 1.0:
        raise ScenarioError("field 'default_reflectivity': must be in [0, 1]")


# Model instance names the builder itself gives (the world; an agent's foam block).
RESERVED_NAMES = ("world_scene", "WorldModelInstance", "DefaultModelInstance")


def _check_agents_and_objects(s: Scenario) -> None:
    """Agents and static objects; every model instance needs its own name (a model file may be
    used by several: each is renamed on load)."""
    names = {s.ego.name, *RESERVED_NAMES}
    names.update(f"{a.name}_foam_block" for a in s.agents if a.foam_block)

    def unique(path: str, name: str) -> None:
        if name in names:
            raise ScenarioError(f"field '{path}.name': duplicate or reserved name '{name}'")
        names.add(name)

    if s.ego.name in RESERVED_NAMES:
        raise ScenarioError(f"field 'ego.name': reserved name '{s.ego.name}'")
    for i, a in enumerate(s.agents):
        p = f"agents[{i}]"
        unique(p, a.name)
        _model_exists(f"{p}.model", a.model)
        _check_path(f"{p}.path", a.path)
        _check_speed(f"{p}.speed_mps", a.speed_mps)
        _check_dynamics(f"{p}.dynamics", a.dynamics)
        a.profile.validate(f"{p}.profile")
    for i, o in enumerate(s.static_objects):
        p = f"static_objects[{i}]"
        unique(p, o.name)
        _model_exists(f"{p}.model", o.model)
        if len(o.pose) != 3:
            raise ScenarioError(f"field '{p}.pose': expected [x, y, yaw_deg]")


def _check_infrastructure(s: Scenario) -> None:
    s.infrastructure_camera.validate("infrastructure_camera")
    s.v2i.validate("v2i")
    if Policy.of(s.policy).connected:
        check_sees_junction(s.infrastructure_camera)


# How far off the rover's path an approach lane's first point (its conflict point) may lie (m).
APPROACH_OFF_PATH_M = 0.5


def _check_approaches(s: Scenario) -> None:
    path = Path_(s.ego.path) if len(s.ego.path) >= 2 else None
    for i, a in enumerate(s.occlusion_approaches):
        if len(a.lane) < 2 or any(len(p) != 2 for p in a.lane):
            raise ScenarioError(f"field 'occlusion_approaches[{i}].lane': needs two or more [x, y] points")
        off = abs(path.project(a.lane[0])[1]) if path is not None else 0.0
        if off > APPROACH_OFF_PATH_M:
            raise ScenarioError(
                f"field 'occlusion_approaches[{i}].lane': its first point {list(a.lane[0])} is {off:.2f} m off the "
                f"rover's path; an approach starts where it meets the path (its conflict point)"
            )


def _check_perception_and_control(s: Scenario) -> None:
    s.obstacle_detector.validate(prefix="obstacle_detector")
    s.oracle.validate(prefix="oracle")
    s.controller.validate(prefix="controller")
    _check_lookahead(s)


# In this order: the first failing check names its field.
def _check_placements(s: Scenario) -> None:
    """No vehicle starts inside a wall, an object or another vehicle; no path leaves the world."""
    world = str(world_file(s.junction)) if s.world == GENERATED_WORLD else s.world

    def frozen(path):
        return tuple(tuple(p) for p in path)

    vehicles = [("ego", s.ego.name, s.ego.model, frozen(s.ego.path), s.ego.start_s_m)]
    vehicles += [(f"agents[{i}]", a.name, a.model, frozen(a.path), a.start_s_m) for i, a in enumerate(s.agents)]
    objects = [(f"static_objects[{i}]", o.name, o.model, tuple(o.pose)) for i, o in enumerate(s.static_objects)]
    files = tuple(
        (f, resolve_model_uri(f).stat().st_mtime_ns)
        for f in {world, *(v[2] for v in vehicles), *(o[2] for o in objects)}
    )
    _placements_checked(world, tuple(vehicles), tuple(objects), files)


@functools.lru_cache(maxsize=256)
def _placements_checked(world: str, vehicles: tuple, objects: tuple, files: tuple) -> None:
    """The placement check (vehicle/placement.py), once per set of inputs (``files``: the model
    files and their versions)."""
    _placement_checker(world, tuple(v[:4] for v in vehicles), objects, files).check([v[4] for v in vehicles])


@functools.lru_cache(maxsize=8)
def _placement_checker(world: str, vehicles: tuple, objects: tuple, files: tuple):
    """The world and models loaded for the placement check, once per set of them (a sweep's
    trials vary the starts): ``vehicles`` without their starts."""
    from lbdrake.vehicle.placement import PlacementChecker

    # Validation is silent: Drake's warnings on the world's geometry (e.g. a texture it ignores
    # for illustration) would be a second line before a one-line error. Drake warns once per
    # process, so the build does not repeat them.
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.ERROR)
    try:
        return PlacementChecker(world, vehicles, objects)
    finally:
        drake_log.setLevel(level)


def _fault_targets(s: Scenario) -> set:
    """The producers this scenario has, that a fault can act on (the build places each gate;
    lbdrake/faults/injection.py says what each needs)."""
    policy, ekf = Policy.of(s.policy), s.localization in ("ekf", "ekf_passive")
    sensors = s.perception_source == "sensors"
    out = set()
    if policy.connected:
        out |= {"v2i", "pole_camera"}
    if s.ego.lidars and (sensors or ekf):
        out.add("lidar")
    if sensors and s.ego.stereo.enabled:
        out.add("stereo")
    if ekf:
        out |= {"imu", "scan_matcher"} | ({"gnss"} if s.gnss.enabled else set())
    return out


def _check_faults(s: Scenario) -> None:
    present = _fault_targets(s)
    for i, f in enumerate(s.faults):
        f.validate(f"faults[{i}]")
        if f.target not in present:
            raise ScenarioError(
                f"field 'faults[{i}].target': nothing in this scenario receives '{f.target}' "
                f"(it needs {NEEDS[f.target]})"
            )


_CHECKS = (
    _check_numbers,
    _check_modes,
    _check_localization,
    _check_world,
    _check_simulation,
    _check_ego,
    _check_lidars,
    _check_agents_and_objects,
    _check_infrastructure,
    _check_approaches,
    _check_perception_and_control,
    _check_time_step,
    _check_faults,
    _check_placements,
)


def _validate(s: Scenario) -> None:
    for check in _CHECKS:
        check(s)


# --------------------------------------------------------------------------------------------


def scenario_names(filename: str | Path) -> list[str]:
    data = _read_file(Path(filename))
    return list(data)


def _read_file(path: Path) -> dict:
    return _read_text(path)[1]


# A scenario file is parsed twice per scenario loaded (the raw check, then Drake's typed load),
# and a sweep, a family run or a test session loads many scenarios of one file: both parses
# are kept per process, keyed by the file's text (so an edited file is parsed afresh), and
# handed out as copies.
@functools.lru_cache(maxsize=32)
def _parsed(text: str):
    return load_yaml(text)


@functools.lru_cache(maxsize=256)
def _typed(text: str, name: str) -> Scenario:
    return yaml_load_typed(schema=Scenario, data=text, child_name=name, defaults=Scenario())


def _read_text(path: Path) -> tuple[str, dict]:
    """The file's text and its scenarios (raw YAML)."""
    if not path.is_file():
        raise ScenarioError(f"{path}: no such scenario file")
    text = path.read_text()
    try:
        data = copy.deepcopy(_parsed(text))
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict) or not data:
        raise ScenarioError(f"{path}: expected a mapping of named scenarios at the root")
    return text, data


def load_scenario(filename: str | Path, name: str, overrides: typing.Sequence[str] = ()) -> Scenario:
    """Loads scenario ``name`` from ``filename`` and applies YAML ``overrides`` in order.

    Raises ScenarioError with one line naming the file, the scenario and the field."""
    path = resolve_scenario_file(filename)
    file_text, data = _read_text(path)
    where = f"{filename}: scenario '{name}'"
    if name not in data:
        close = difflib.get_close_matches(name, list(data), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ScenarioError(f"{path}: unknown scenario '{name}'{hint}; available: {', '.join(map(str, data))}")
    raw = data[name] if data[name] is not None else {}
    try:
        _check_node(raw, Scenario, "")
        scenario = copy.deepcopy(_typed(file_text, name))
        scenario = _written_patterns_first(scenario, raw)
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None
    # Plain model paths written in a file are relative to that file (like an SDF's includes);
    # those given with --set are relative to the current directory, like any command-line path.
    scenario = _models_relative_to(scenario, path.resolve().parent)
    scenario = register_packages(scenario, path.resolve().parent, where)
    for text in overrides:
        scenario = apply_override(scenario, text, where=f"{where}: --set '{text}'")
    scenario = register_packages(scenario, Path.cwd(), where)
    try:
        scenario = follow_junction(scenario)
        _validate(scenario)
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None
    return scenario


def follow_junction(s: Scenario) -> Scenario:
    """With ``world: junction``: the rover's path, agents' arm paths, the approaches and the pole
    camera's pose and grid from the generated junction, wherever the scenario left them at their
    defaults (so what a file sets explicitly wins)."""
    if s.world != GENERATED_WORLD:
        return s
    try:
        g = generate(s.junction)
    except ScenarioError as e:
        raise ScenarioError(str(e)) from None
    ego, defaults = s.ego, Scenario()
    if ego.path == defaults.ego.path:
        ego = dc.replace(ego, path=g.rover_path)
    agents = []
    for i, a in enumerate(s.agents):
        if a.arm:
            if a.arm not in g.agent_paths:
                raise ScenarioError(
                    f"field 'agents[{i}].arm': '{a.arm}' is not an arm of this "
                    f"{s.junction.kind} junction (one of {', '.join(g.agent_paths)})"
                )
            a = dc.replace(a, path=g.agent_paths[a.arm])
        agents.append(a)
    approaches = s.occlusion_approaches or [
        ApproachConfig(name=a.name, lane=[list(p) for p in a.lane], height_m=a.height_m) for a in g.approaches
    ]
    cam, default_cam = s.infrastructure_camera, defaults.infrastructure_camera
    cam = dc.replace(
        cam, **{k: v for k, v in g.pole_camera_fields().items() if getattr(cam, k) == getattr(default_cam, k)}
    )
    return dc.replace(s, ego=ego, agents=agents, occlusion_approaches=approaches, infrastructure_camera=cam)


def _models_relative_to(scenario: Scenario, base: Path) -> Scenario:
    s = dc.replace(
        scenario,
        world=absolute_model_uri(scenario.world, base) if scenario.world != GENERATED_WORLD else scenario.world,
        ego=dc.replace(scenario.ego, model=absolute_model_uri(scenario.ego.model, base)),
        agents=[dc.replace(a, model=absolute_model_uri(a.model, base)) for a in scenario.agents],
        static_objects=[dc.replace(o, model=absolute_model_uri(o.model, base)) for o in scenario.static_objects],
    )
    return s


def register_packages(scenario: Scenario, base: Path | None = None, where: str = "scenario") -> Scenario:
    """Adds the scenario's ``package_paths`` to this process (a sweep worker does it when it
    builds the scenario) and returns the scenario with each folder absolute (from ``base``)."""
    folders = {}
    for name, folder in scenario.package_paths.items():
        folders[name] = str(Path(folder) if Path(folder).is_absolute() else (base or Path.cwd()) / folder)
        add_package_path(name, folders[name], where=f"{where}: field 'package_paths.{name}'")
    return dc.replace(scenario, package_paths=folders) if folders != scenario.package_paths else scenario


def apply_override(scenario: Scenario, text: str, where: str = "override") -> Scenario:
    """Applies one YAML mapping (``'policy: connected'``, ``'ego.cruise_speed_mps: 2.0'``)."""
    try:
        data = load_yaml(text)
    except yaml.YAMLError as e:
        raise ScenarioError(f"{where}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected 'field: value'")
    try:
        data = _expand_dotted(data, scenario)
        _check_node(data, Scenario, "")
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None
    loaded = yaml_load_typed(schema=Scenario, data=yaml.safe_dump(data), defaults=scenario)
    return _written_patterns_first(loaded, data)


def validate_scenario(scenario: Scenario, where: str = "scenario") -> None:
    try:
        _validate(scenario)
    except ScenarioError as e:
        raise ScenarioError(f"{where}: {e}") from None


def dump_scenario(scenario: Scenario, name: str) -> str:
    """The text of a scenario file holding ``scenario`` as scenario ``name``, every field
    written out, which ``load_scenario(file, name)`` loads back to an equal Scenario.

    Written with ``yaml_dump_typed``, then with two changes so that the file reproduces the run
    wherever it is read: plain relative model paths become absolute (resolved as the loader
    resolves them now, from the current directory), and ``surface_reflectivity`` keeps its
    order (``yaml_dump_typed`` sorts a mapping's keys, but the first matching pattern wins).
    Raises ValueError for a scenario built without one of the default reflectivity patterns:
    the loader would merge it back in, so no file can hold that scenario."""
    missing = [p for p in Scenario().surface_reflectivity if p not in scenario.surface_reflectivity]
    if missing:
        raise ValueError(
            f"scenario '{name}' cannot be written: surface_reflectivity lacks the default "
            f"pattern(s) {', '.join(missing)} (set them to a value instead)"
        )
    resolved = copy.deepcopy(scenario)
    if resolved.world != GENERATED_WORLD:
        resolved.world = absolute_model_uri(resolved.world)
    for model in (resolved.ego, *resolved.agents, *resolved.static_objects):
        model.model = absolute_model_uri(model.model)
    document = load_yaml(yaml_dump_typed(resolved, schema=Scenario, child_name=name))
    document[name]["surface_reflectivity"] = dict(resolved.surface_reflectivity)
    header = f"# Resolved scenario '{name}' as run (lbdrake.scenario.dump_scenario).\n"
    return header + yaml.dump(document, Dumper=_DrakeLayoutDumper, sort_keys=False, default_flow_style=None)


class _DrakeLayoutDumper(yaml.SafeDumper):
    """yaml_dump_typed's layout: a list of scalars on one line, a mapping over several lines."""

    def serialize_node(self, node, parent, index):
        if isinstance(node, yaml.MappingNode):
            node.flow_style = not node.value
        return super().serialize_node(node, parent, index)
