"""Bad input of every kind, for every subcommand: rejected before anything is built, simulated or
written, with one line naming the file, the scenario and the field (or the argument), exit code 2
from the command line, no traceback, and nothing left in the output folder.

Most cases load the scenario in-process (``load_scenario``) or call ``lbdrake.cli.main`` in-process
(fast); a few run ``python -m lbdrake.cli`` as a user would, which also shows that nothing else
(Drake's warnings, a crash in C++) reaches stderr."""

import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import MODELS, REPO, SCENARIOS
from lbdrake.cli import main
from lbdrake.comms.v2i_link import V2iConfig
from lbdrake.errors import ScenarioError
from lbdrake.estimation.ekf import EkfConfig
from lbdrake.estimation.scan_matcher import ScanMatcherConfig
from lbdrake.scenario import load_scenario
from lbdrake.sensors.gnss import GnssConfig
from lbdrake.sensors.imu import ImuConfig
from lbdrake.sensors.lidar import LidarConfig
from lbdrake.sensors.stereo_camera import StereoCameraConfig

FILE = SCENARIOS / "blind_corner.yaml"
NAME = "condition_1"


def _one_line(msg: str) -> str:
    lines = msg.strip().splitlines()
    assert len(lines) == 1, msg
    assert "Traceback" not in msg
    return lines[0]


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    """Model and scan files that are not what they claim to be."""
    d = tmp_path_factory.mktemp("bad_files")
    (d / "not_sdf.sdf").write_text("this is not XML\n")
    (d / "truncated.sdf").write_text((MODELS / "blind_corner.sdf").read_text()[:300])
    (d / "empty.sdf").write_text("")
    (d / "no_model.sdf").write_text('<?xml version="1.0"?><sdf version="1.9"></sdf>\n')
    (d / "world.txt").write_text((MODELS / "blind_corner.sdf").read_text())
    np.save(d / "ok.npy", np.random.default_rng(0).uniform(-5, 5, (200, 3)))
    np.save(d / "few.npy", np.zeros((3, 3)))
    np.save(d / "nan.npy", np.full((200, 3), np.nan))
    np.save(d / "flat.npy", np.zeros(200))
    (d / "garbage.npz").write_bytes(b"not a zip file")
    (d / "scan.txt").write_text("1 2 3\n")
    (d / "a_file").write_text("I am a file\n")
    return d


# --- scenario values: in-process load_scenario -----------------------------------------------

# (override, field named, a word of the message that says why)
NON_FINITE = [
    ("ego.lidars[0].rotation_rate_hz: .nan", "ego.lidars[0].rotation_rate_hz", "finite"),
    ("ego.lidars[0].range_sigma_m: .nan", "ego.lidars[0].range_sigma_m", "finite"),
    ("ego.lidars[0].mount.xyz: [0, 0, .nan]", "ego.lidars[0].mount.xyz[2]", "finite"),
    ("ego.imu.noise_scale: .nan", "ego.imu.noise_scale", "finite"),
    ("ego.imu.noise_scale: -.inf", "ego.imu.noise_scale", "finite"),
    ("gnss.sigma_horizontal_m: .nan", "gnss.sigma_horizontal_m", "finite"),
    ("gnss.zones: [{box: [0, 0, .inf, 1]}]", "gnss.zones[0].box[2]", "finite"),
    ("v2i.latency_s: .nan", "v2i.latency_s", "finite"),
    ("v2i.rate_hz: .inf", "v2i.rate_hz", "finite"),
    ("v2i.jitter_s: .inf", "v2i.jitter_s", "finite"),
    ("friction_mu: .nan", "friction_mu", "finite"),
    ("ego.cruise_speed_mps: .inf", "ego.cruise_speed_mps", "finite"),
    ("ego.path: [[0, 0], [.inf, 0]]", "ego.path[1][0]", "finite"),
    ("ego.dynamics.dead_time_s: .nan", "ego.dynamics.dead_time_s", "finite"),
    ("ego.stereo.baseline_m: .nan", "ego.stereo.baseline_m", "finite"),
    ("static_objects: [{name: parked, pose: [.nan, 0, 0]}]", "static_objects[0].pose[0]", "finite"),
    ('surface_reflectivity: {"*": .nan}', "surface_reflectivity.*", "finite"),
    ("infrastructure_camera.position: [.nan, -4.65, 2.5]", "infrastructure_camera.position[0]", "finite"),
    ("controller.horizon_s: .inf", "controller.horizon_s", "finite"),
    ("simulation.plant_time_step_s: .nan", "simulation.plant_time_step_s", "finite"),
    ("junction.setback_m: .nan", "junction.setback_m", "finite"),
]

OUT_OF_RANGE = [
    # The shortest period the plant must resolve here is the IMU's (200 Hz, EKF localization).
    ("simulation.plant_time_step_s: 10", "simulation.plant_time_step_s", "at most 0.005 s"),
    ("simulation.plant_time_step_s: 0.03", "simulation.plant_time_step_s", "IMU's sample period"),
    (
        "agents[0].dynamics.lateral_slip_time_constant_s: 0.0001",
        "simulation.plant_time_step_s",
        "agents[0].dynamics.lateral_slip_time_constant_s",
    ),
    ("ego.dynamics.actuator_period_s: 1", "ego.dynamics.actuator_period_s", "at most 0.05 s"),
    ("ego.lidars[0].rotation_rate_hz: 1e9", "ego.lidars[0].rotation_rate_hz", "rays per second"),
    ("ego.lidars[0].rotation_rate_hz: 150", "ego.lidars[0].rotation_rate_hz", "(0, 100] Hz"),
    ("ego.lidars[0].azimuth_step_deg: 1e-5", "ego.lidars[0].azimuth_step_deg", "rays per revolution"),
    ("ego.lidars[0].azimuth_step_deg: 720", "ego.lidars[0].azimuth_step_deg", "field of view"),
    ("ego.lidars[0].slices_per_revolution: 100000", "ego.lidars[0].slices_per_revolution", "slice events"),
    ("ego.stereo: {width: 100000, height: 100000}", "ego.stereo.width", "MiB per frame"),
    ("ego.stereo.rate_hz: 500", "ego.stereo.rate_hz", "(0, 120] fps"),
    ("ego.stereo.image_noise_std: -1", "ego.stereo.image_noise_std", ">= 0"),
    ("infrastructure_camera: {width: 100000, height: 100000}", "infrastructure_camera.width", "MiB per frame"),
    ("infrastructure_camera.grid_points: 1000000", "infrastructure_camera.grid_points", "in [3, 1000]"),
    ("ego.cruise_speed_mps: 1e6", "ego.cruise_speed_mps", "[0, 30] m/s"),
    ("agents[0].speed_mps: 1e6", "agents[0].speed_mps", "[0, 30] m/s"),
    ("ego.dynamics.max_accel_mps2: 100", "ego.dynamics.max_accel_mps2", "mu g"),
    ("ego.dynamics.max_decel_mps2: 1e-4", "ego.dynamics.max_decel_mps2", "stopping distance"),
    ("friction_mu: 1e-6", "friction_mu", "stopping distance"),
    ("controller.horizon_s: 1e4", "controller.horizon_s", "look-ahead"),
    ("controller.prediction_step_s: 1e-6", "controller.prediction_step_s", "prediction steps"),
    ("controller.rate_hz: 1e6", "controller.rate_hz", "1000 Hz"),
    ("simulation.duration_s: 1e7", "simulation.duration_s", "at most 3600 s"),
    ("v2i.rate_hz: 500", "v2i.rate_hz", "(0, 100] Hz"),
    ("v2i.latency_s: 100", "v2i.latency_s", "[0, 10] s"),
    ("ego.imu.noise_scale: -1", "ego.imu.noise_scale", ">= 0"),
    ("gnss.sigma_vertical_m: 0", "gnss.sigma_vertical_m", "> 0"),
    # YAML 1.2 numbers are numbers, but an integer field still wants an integer.
    ("seed: 1e3", "seed", "expected an integer"),
    ("ego.stereo.width: 6.4e2", "ego.stereo.width", "expected an integer"),
    (
        "obstacle_detector.tracker.tentative_coast_s: 2.0",
        "obstacle_detector.tracker.tentative_coast_s",
        "at most as long as a confirmed one",
    ),
    ("infrastructure_camera.detector.tracker.gate_m: 0.0", "infrastructure_camera.detector.tracker.gate_m", "> 0"),
]

MODELS_BAD = [
    ("world: {D}/not_sdf.sdf", "world", "not a loadable SDFormat/URDF model"),
    ("world: {D}/truncated.sdf", "world", "not a loadable SDFormat/URDF model"),
    ("world: {D}/empty.sdf", "world", "not a loadable SDFormat/URDF model"),
    ("world: {D}/no_model.sdf", "world", "not a loadable SDFormat/URDF model"),
    ("world: {D}/world.txt", "world", "not a loadable SDFormat/URDF model"),
    ("world: {D}/missing.sdf", "world", "not found"),
    ("world: package://lbdrake/rc_car.sdf", "world", "not a world"),
    ("agents[0].model: package://lbdrake/blind_corner.sdf", "agents[0].model", 'no link named "body"'),
    ("agents[0].model: {D}/truncated.sdf", "agents[0].model", "not a loadable SDFormat/URDF model"),
    ("ego.model: package://lbdrake/blind_corner.sdf", "ego.model", 'no link named "body"'),
    (
        "static_objects: [{name: p, model: package://lbdrake/blind_corner.sdf}]",
        "static_objects[0].model",
        'no link named "body"',
    ),
]


@pytest.mark.parametrize("override,field,why", NON_FINITE + OUT_OF_RANGE + MODELS_BAD)
def test_bad_scenario_value_is_one_line_naming_file_scenario_and_field(override, field, why, bad_files):
    override = override.replace("{D}", str(bad_files))
    with pytest.raises(ScenarioError) as e:
        load_scenario(FILE, NAME, [override])
    line = _one_line(str(e.value))
    assert line.startswith(f"{FILE}: scenario '{NAME}': ")
    assert f"field '{field}'" in line and why in line


def test_bad_values_in_a_scenario_file_name_the_file(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("mine:\n  v2i: {latency_s: .nan}\n")
    with pytest.raises(ScenarioError, match=r"mine.yaml: scenario 'mine': field 'v2i.latency_s': must be a finite"):
        load_scenario(f, "mine")


@pytest.mark.parametrize(
    "config,prefix,field",
    [
        (V2iConfig(latency_s=math.nan), "v2i", "latency_s"),
        (V2iConfig(jitter_s=math.inf), "v2i", "jitter_s"),
        (V2iConfig(rate_hz=math.inf), "v2i", "rate_hz"),
        (LidarConfig(rotation_rate_hz=math.nan), "lidar", "rotation_rate_hz"),
        (LidarConfig(range_sigma_m=math.nan), "lidar", "range_sigma_m"),
        (LidarConfig(detection_softness=math.nan), "lidar", "detection_softness"),
        (ImuConfig(noise_scale=math.nan), "imu", "noise_scale"),
        (GnssConfig(sigma_horizontal_m=math.nan), "gnss", "sigma_horizontal_m"),
        (StereoCameraConfig(disparity_sigma_px=math.nan), "stereo", "disparity_sigma_px"),
        (ScanMatcherConfig(ndt_resolutions_m=[math.nan]), "scan_matcher", "ndt_resolutions_m"),
    ],
)
def test_config_validate_rejects_nan_and_infinity_by_itself(config, prefix, field):
    # Without the loader's walk over every number: a check like `v < 0` lets NaN through.
    with pytest.raises(ScenarioError, match=rf"field '{prefix}\.{field}'"):
        config.validate(prefix)


def test_ekf_validate_rejects_nan():
    with pytest.raises(ScenarioError, match=r"field 'ekf\.process_noise_scale'"):
        EkfConfig(process_noise_scale=math.nan).validate("ekf", 200.0)


# --- numbers as users write them, and the limits themselves ----------------------------------


def test_yaml_1_2_numbers_are_read_as_numbers(tmp_path):
    s = load_scenario(
        FILE,
        NAME,
        ["friction_mu: 0.85e0", "simulation.plant_time_step_s: 1e-3", "ego.cruise_speed_mps: 12e-1", "seed: 7"],
    )
    assert (s.friction_mu, s.simulation.plant_time_step_s, s.ego.cruise_speed_mps, s.seed) == (0.85, 0.001, 1.2, 7)
    assert type(s.seed) is int
    f = tmp_path / "mine.yaml"
    f.write_text("mine:\n  friction_mu: 5e-1\n  v2i: {latency_s: 1.0e-1, rate_hz: 1e1}\n")
    s = load_scenario(f, "mine")
    assert (s.friction_mu, s.v2i.latency_s, s.v2i.rate_hz) == (0.5, 0.1, 10.0)


def test_the_limits_themselves_are_accepted():
    # Every bound is inclusive: the IMU's period as the plant step, 30 m/s, a 100 Hz lidar.
    s = load_scenario(
        FILE,
        NAME,
        [
            "simulation.plant_time_step_s: 0.005",
            "ego.cruise_speed_mps: 30",
            "agents[0].speed_mps: 30",
            "ego.lidars[0].rotation_rate_hz: 100",
        ],
    )
    assert s.simulation.plant_time_step_s == 0.005 and s.ego.cruise_speed_mps == 30
    # On ground truth there is no IMU: the controller's 50 Hz period (and the RC car's 0.02 s dead
    # time) bound the step.
    s = load_scenario(FILE, NAME, ["localization: ground_truth", "simulation.plant_time_step_s: 0.02"])
    assert s.simulation.plant_time_step_s == 0.02
    with pytest.raises(ScenarioError, match=r"field 'simulation.plant_time_step_s': 0\.021 s .* at most 0\.02 s$"):
        load_scenario(FILE, NAME, ["localization: ground_truth", "simulation.plant_time_step_s: 0.021"])


# --- the command line, in-process: main(argv) -------------------------------------------------


def _tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _cli_cases():
    f, n = str(FILE), NAME
    return [
        # (argv, text the error line holds); {d}: the bad-files folder, {out}: a fresh --out.
        (["run", f, "--scenario", n, "--out", "{d}/a_file"], "--out: "),
        (["run", f, "--scenario", n, "--out", "{d}/a_file/sub"], "--out: "),
        (["run", f, "--scenario", n, "--out", "/proc/1/lbdrake_out"], "not writable"),
        (["run", f, "--scenario", n, "--set", "v2i.latency_s: .nan", "--out", "{out}"], "field 'v2i.latency_s'"),
        (["run", f, "--scenario", n, "--bogus"], "unrecognized arguments: --bogus"),
        (["run", f], "--scenario"),
        (["diagram", f, "--scenario", n, "--out", "{out}/diagram.foo"], "--out: unknown picture format"),
        (["diagram", f, "--scenario", n, "--out", "{d}"], "--out: "),
        (["scan", f, "--scenario", n, "--at", "nan", "--out", "{out}"], "--at: "),
        (["scan", f, "--scenario", n, "--at", "-5", "--out", "{out}"], "--at: "),
        (["scan", f, "--scenario", n, "--at", "1e9", "--out", "{out}"], "--at: "),
        (["scan", f, "--scenario", n, "--at", "abc", "--out", "{out}"], "argument --at"),
        (["scan", f, "--scenario", n, "--out", "{d}/a_file"], "--out: "),
        (["calibrate-lidars", "{d}/ok.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 0", "--voxel", "0"], "--voxel: "),
        (["calibrate-lidars", "{d}/ok.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 0", "--voxel", "nan"], "--voxel: "),
        (["calibrate-lidars", "{d}/ok.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 0", "--voxel", "-1"], "--voxel: "),
        (["calibrate-lidars", "{d}/ok.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 nan"], "--guess: "),
        (["calibrate-lidars", "{d}/ok.npy", "{d}/ok.npy", "--guess", "0 0 0"], "--guess: "),
        (["calibrate-lidars", "{d}/none.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 0"], "source: "),
        (["calibrate-lidars", "{d}/ok.npy", "{d}/scan.txt", "--guess", "0 0 0 0 0 0"], "target: "),
        (["calibrate-lidars", "{d}/few.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 0"], "source: "),
        (["calibrate-lidars", "{d}/nan.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 0"], "source: "),
        (["calibrate-lidars", "{d}/flat.npy", "{d}/ok.npy", "--guess", "0 0 0 0 0 0"], "source: "),
        (["calibrate-lidars", "{d}/garbage.npz", "{d}/ok.npy", "--guess", "0 0 0 0 0 0"], "source: "),
        (["eval-localization", f, "--scenario", n, "--out", "{d}/a_file"], "--out: "),
        (["eval-localization", f, "--scenario", n, "--matchers", "sonar", "--out", "{out}"], "--matchers: "),
        (["sweep", f, "--scenario", n, "--trials", "2", "--seed", "-1", "--out", "{out}"], "--seed: "),
        (["sweep", f, "--scenario", n, "--trials", "2", "--workers", "0", "--out", "{out}"], "--workers: "),
        (["sweep", f, "--scenario", n, "--trials", "2", "--workers", "1000000", "--out", "{out}"], "--workers: "),
        (["sweep", f, "--scenario", n, "--trials", "0", "--out", "{out}"], "--trials: "),
        (["sweep", f, "--scenario", n, "--trials", "abc", "--out", "{out}"], "argument --trials"),
        (["sweep", f, "--scenario", n, "--trials", "2", "--out", "{d}/a_file"], "--out: "),
        (
            ["sweep", f, "--scenario", n, "--trials", "2", "--vary", "v2i.latency_s=uniform(0, 100)", "--out", "{out}"],
            "field 'v2i.latency_s'",
        ),
        (["reproduce", "seed003", "--jobs", "1000000", "--out", "{out}"], "--jobs: "),
        (["reproduce", "seed003", "--trials", "0", "--out", "{out}"], "--trials: "),
        (["reproduce", "seed003", "--matrix-trials", "-1", "--out", "{out}"], "--matrix-trials: "),
        (["reproduce", "seed003", "--only", "table9", "--out", "{out}"], "--only: "),
        (["reproduce", "seed003", "--out", "{d}/a_file"], "--out: "),
        (["reproduce", "family", "--jobs", "0", "--out", "{out}"], "--jobs: "),
        (["reproduce", "family", "--out", "{d}/a_file"], "--out: "),
        (["reproduce", "seed004"], "unknown study"),
        (["reproduce", "faults", "--only", "lidar", "--out", "{out}"], "--only: "),
        (["reproduce", "faults", "--jobs", "0", "--out", "{out}"], "--jobs: "),
        (["reproduce", "faults", "--out", "{d}/a_file"], "--out: "),
        (["report", "{d}/a_file"], "report: "),
        (["report", "{out}"], "report: "),
    ]


def _cli_id(v):
    return " ".join(v).replace(str(FILE), "FILE") if isinstance(v, list) else v


@pytest.mark.parametrize("argv,needle", _cli_cases(), ids=_cli_id)
def test_cli_bad_input_is_one_line_and_exit_code_2(argv, needle, bad_files, tmp_path, capfd):
    out = tmp_path / "out"
    argv = [a.format(d=bad_files, out=out) for a in argv]
    before = _tree(bad_files)
    assert main(argv) == 2
    _, err = capfd.readouterr()
    line = _one_line(err)
    assert line.startswith("lbdrake: error: ") and needle in line
    assert not out.exists() and _tree(bad_files) == before


# --- the command line as a user runs it -------------------------------------------------------


@pytest.mark.parametrize(
    "args,needle",
    [
        (["scan", str(FILE), "--scenario", NAME, "--at", "nan"], "--at: "),  # was a Drake abort
        (
            ["run", str(FILE), "--scenario", NAME, "--set", "simulation.plant_time_step_s: 10"],
            "field 'simulation.plant_time_step_s'",
        ),
        (["run", str(FILE), "--scenario", NAME, "--set", "ego.lidars[0].rotation_rate_hz: 1.0e9"], "rays per second"),
        (["run", str(FILE), "--scenario", NAME, "--set", "ego.cruise_speed_mps: 1e6"], "[0, 30] m/s"),
        (["run", str(FILE), "--scenario", NAME, "--set", "world: package://lbdrake/rc_car.sdf"], "not a world"),
    ],
)
def test_cli_process_bad_input_is_one_line_and_exit_code_2(args, needle, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "lbdrake.cli", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc.stderr)
    assert line.startswith("lbdrake: error: ") and needle in line
    assert not out.exists()


def test_run_with_an_existing_file_as_out_fails_before_simulating(bad_files):
    proc = subprocess.run(
        [sys.executable, "-m", "lbdrake.cli", "run", str(FILE), "--scenario", NAME, "--out", str(bad_files / "a_file")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 2
    assert _one_line(proc.stderr) == f"lbdrake: error: --out: '{bad_files / 'a_file'}' exists and is not a folder"
    assert proc.stdout == ""  # no outcome printed: nothing was simulated
    assert (bad_files / "a_file").read_text() == "I am a file\n"
