"""Package data and package URIs (lbdrake/paths.py): lbdrake's models and scenario files found
inside the installed package, package://lbdrake/diagrams/... scenario files from any folder,
and a user's own package by --package-path or the scenario's package_paths."""

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from lbdrake import paths
from lbdrake.errors import ScenarioError
from lbdrake.scenario import load_scenario

BLIND_CORNER = "package://lbdrake/diagrams/blind_corner.yaml"


def test_models_and_scenarios_are_found_inside_the_package():
    import lbdrake

    package = Path(lbdrake.__file__).parent
    assert paths.MODELS_DIR == package / "models" and paths.DIAGRAMS_DIR == package / "diagrams"
    assert paths.resolve_model_uri("package://lbdrake/rover.sdf") == package / "models" / "rover.sdf"
    assert paths.resolve_scenario_file(BLIND_CORNER) == package / "diagrams" / "blind_corner.yaml"
    # The checkout's top-level folders are the same files.
    assert (REPO / "models").resolve() == paths.MODELS_DIR.resolve()
    assert (REPO / "diagrams").resolve() == paths.DIAGRAMS_DIR.resolve()


def test_every_tracked_model_and_scenario_file_is_package_data():
    # pyproject's package-data globs must cover every file the package's data folders hold in git.
    import tomllib

    globs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["lbdrake"]
    tracked = subprocess.run(
        ["git", "ls-files", "lbdrake/models", "lbdrake/diagrams"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    assert len(tracked) > 15
    uncovered = [f for f in tracked if not any(Path(f).relative_to("lbdrake").match(g) for g in globs)]
    assert uncovered == []


def test_a_packaged_scenario_loads_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    s = load_scenario(BLIND_CORNER, "condition_3")
    assert s.world == "package://lbdrake/blind_corner.sdf"
    with pytest.raises(ScenarioError, match=r"package://lbdrake/diagrams/nope.yaml: no such scenario file|nope.yaml"):
        load_scenario("package://lbdrake/diagrams/nope.yaml", "condition_3")
    with pytest.raises(ScenarioError, match=r"unknown package 'nobody'"):
        load_scenario("package://nobody/x.yaml", "condition_3")


def _user_package(root: Path) -> Path:
    """A user's package: their own copy of the RC car as a model and a scenario using it."""
    pkg = root / "my_models"
    pkg.mkdir()
    (pkg / "my_car.sdf").write_text((paths.MODELS_DIR / "rc_car.sdf").read_text())
    (pkg / "my_scenarios.yaml").write_text(
        "mine:\n  agents:\n  - {model: 'package://mine/my_car.sdf', speed_mps: 2.0, start_s_m: -4.0}\n"
    )
    return pkg


def test_a_users_package_by_scenario_field_resolves_models_and_is_checked(tmp_path):
    pkg = _user_package(tmp_path)
    f = tmp_path / "scenarios.yaml"
    f.write_text(
        "x:\n  package_paths: {mine2: my_models}\n"
        "  agents:\n  - {model: 'package://mine2/my_car.sdf', speed_mps: 2.0, start_s_m: -4.0}\n"
    )
    s = load_scenario(f, "x")
    assert s.package_paths == {"mine2": str(pkg)}  # relative to the scenario file
    assert paths.resolve_model_uri("package://mine2/my_car.sdf") == pkg / "my_car.sdf"
    bad = tmp_path / "bad.yaml"
    bad.write_text("x:\n  package_paths: {mine3: no_such_folder}\n")
    with pytest.raises(ScenarioError, match=r"bad.yaml: scenario 'x': field 'package_paths.mine3': .* not a folder"):
        load_scenario(bad, "x")


@pytest.mark.parametrize(
    "arg, message",
    [
        ("nameonly", "--package-path: expected NAME=DIR, got 'nameonly'"),
        ("lbdrake=.", "--package-path: the package name 'lbdrake' is lbdrake's own"),
        ("mine=/no/such/dir", "--package-path: package 'mine': '/no/such/dir' is not a folder"),
    ],
)
def test_bad_package_paths_are_one_line_naming_the_argument(arg, message, tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "lbdrake.cli",
            "diagram",
            BLIND_CORNER,
            "--scenario",
            "condition_3",
            "--package-path",
            arg,
            "--out",
            str(tmp_path / "d.dot"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.strip() == f"lbdrake: error: {message}"


def test_cli_runs_a_scenario_file_of_a_users_package_from_another_folder(tmp_path):
    pkg = _user_package(tmp_path)
    work = tmp_path / "elsewhere"
    work.mkdir()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "lbdrake.cli",
            "run",
            "package://mine/my_scenarios.yaml",
            "--scenario",
            "mine",
            "--package-path",
            f"mine={pkg}",
            "--set",
            "simulation.duration_s: 0.2",
            "--out",
            "run",
        ],
        cwd=work,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    # The resolved scenario keeps the user's package, so that it runs again (and in a sweep's workers).
    again = load_scenario(work / "run" / "scenario.yaml", "mine")
    assert again.agents[0].model == "package://mine/my_car.sdf" and again.package_paths == {"mine": str(pkg)}
