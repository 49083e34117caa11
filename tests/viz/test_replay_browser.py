"""A real browser opens replay.html: headless Chromium renders the rover."""

import subprocess

import cv2
import numpy as np
from pydrake.geometry import Meshcat

from conftest import SCENARIOS, chromium_path
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate, write_outputs

ROVER_BGR = np.array([0, 115, 255])  # rover.sdf diffuse 1.0 0.45 0.0


def test_replay_renders_in_headless_chromium(tmp_path):
    chromium = chromium_path()
    assert chromium, "Debian chromium is needed (README set-up installs it)"
    scenario = load_scenario(
        SCENARIOS / "blind_corner.yaml", "condition_1", ["simulation.duration_s: 1.0", "perception_source: sensors"]
    )
    meshcat = Meshcat()
    result = simulate(scenario, name="condition_1", meshcat=meshcat, record=True)
    # The lidar's scans and the stereo clouds are in the scene (and its recording).
    assert meshcat.HasPath("/sensors/stereo/0")
    assert meshcat.HasPath("/sensors/top_lidar/0") and meshcat.HasPath("/sensors/top_lidar/2")
    html = write_outputs(result, tmp_path)["replay"]
    shot = tmp_path / "shot.png"
    subprocess.run(
        [
            chromium,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--no-first-run",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--window-size=1024,768",
            "--timeout=15000",
            f"--screenshot={shot}",
            html.as_uri(),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (768, 1024)
    assert img.std() > 10, "blank screenshot"
    # Pixels of the rover's orange (any shading of it).
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    orange = cv2.inRange(hsv, (8, 150, 90), (22, 255, 255))
    assert np.count_nonzero(orange) > 100, "the rover is not in the picture"
