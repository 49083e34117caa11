"""docs/scenario_reference.md is what scripts/scenario_reference.py writes from the code."""

import dataclasses as dc
import importlib.util
import typing

import pytest

from conftest import REPO
from lbdrake.scenario import EgoConfig, Scenario


@pytest.fixture(scope="module")
def reference():
    spec = importlib.util.spec_from_file_location("scenario_reference", REPO / "scripts" / "scenario_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def rendered(reference):
    return reference.render()


def test_the_committed_reference_is_what_the_code_gives(rendered):
    committed = (REPO / "docs" / "scenario_reference.md").read_text()
    assert committed == rendered, "docs/scenario_reference.md is stale: run make docs"


def test_every_field_of_every_config_has_a_row(rendered, reference):
    for f in dc.fields(Scenario):
        assert f"| `{f.name}` |" in rendered
    paths = [row.path for section in reference.walk(Scenario, Scenario()) for row in section.rows]
    assert len(paths) == len(set(paths)) > 250
    for path in (
        "ego.lidars[].mount.xyz",
        "agents[].dynamics.dead_time_s",
        "junction.setback_m",
        "gnss.zones[].mode",
        "faults[].target",
        "infrastructure_camera.detector.tracker.gate_m",
    ):
        assert f"| `{path}` |" in rendered


def test_comments_units_seeds_and_refusals_come_from_the_code(reference, rendered):
    docs = reference.field_comments(EgoConfig)
    assert docs["lidars"].startswith("The rover's lidars") and "seed 003" in reference.seeds_cited(docs["lidars"])
    assert [reference.unit_of(n) for n in ("speed_mps", "max_decel_mps2", "rate_hz", "setback_m", "hfov_deg")] == [
        "m/s",
        "m/s²",
        "Hz",
        "m",
        "deg",
    ]
    assert reference.type_name(typing.get_type_hints(Scenario)["agents"]) == "list[AgentConfig]"
    row = next(line for line in rendered.splitlines() if line.startswith("| `agents[].speed_mps` |"))
    assert "| m/s |" in row and "must be in [0, 30] m/s" in row and "seed 003" in row
    row = next(line for line in rendered.splitlines() if line.startswith("| `policy` |"))
    assert "onboard, onboard_cautious, connected, connected_cautious" in row
