"""Where the faults enter the diagram (lbdrake/faults/injection.py): a gate per fault only where
the scenario has faults, so a fault-free diagram is the same as before."""

import pytest

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.faults.fault_gate import FaultGate
from lbdrake.faults.injection import FaultInjector
from lbdrake.faults.timeline import KINDS, FaultConfig
from lbdrake.scenario import _fault_targets, load_scenario

FILE = SCENARIOS / "blind_corner.yaml"


def _gates(*faults, localization="ekf"):
    s = load_scenario(
        FILE,
        "condition_2",
        [
            "perception_source: oracle",
            f"localization: {localization}",
            "gnss: {enabled: true}",
            "faults: [" + ", ".join(faults) + "]",
        ],
    )
    built = build(s)
    return built, sorted(x.get_name() for x in built.diagram.GetSystems() if isinstance(x, FaultGate))


def test_a_fault_free_diagram_has_no_gate_and_logs_no_fault_series():
    built, gates = _gates()
    assert gates == [] and not any(k.startswith("fault_") for k in built.loggers)


def test_one_gate_per_fault_in_the_order_given_and_the_last_one_logged():
    built, gates = _gates(
        "{target: lidar, kind: freeze, start_s: 1}",
        "{target: lidar, kind: blackout, start_s: 2}",
        "{target: gnss, kind: blackout}",
        "{target: scan_matcher, kind: blackout}",
    )
    assert gates == [
        "fault_gnss_0_blackout",
        "fault_lidar_0_freeze",
        "fault_lidar_1_blackout",
        "fault_scan_matcher_0_blackout",
    ]
    assert {k for k in built.loggers if k.startswith("fault_")} == {"fault_lidar", "fault_gnss", "fault_scan_matcher"}
    # The lidar's readers get the chain's end: lidar -> freeze -> blackout -> deskew.
    assert _source(built, built.localization.deskew, "scan") == ("fault_lidar_1_blackout", "out")
    assert _source(built, _system(built, "fault_lidar_1_blackout"), "in") == ("fault_lidar_0_freeze", "out")
    assert _source(built, _system(built, "fault_lidar_0_freeze"), "in") == (built.lidars[0].get_name(), "scan")
    assert _source(built, built.localization.ekf, "gnss") == ("fault_gnss_0_blackout", "out")


def _system(built, name):
    (x,) = [x for x in built.diagram.GetSystems() if x.get_name() == name]
    return x


def _source(built, system, port: str) -> tuple[str, str]:
    """(system name, output port name) feeding ``system``'s input ``port``."""
    src, out = built.diagram.connection_map()[(system, system.GetInputPort(port).get_index())]
    return src.get_name(), src.get_output_port(out).get_name()


# -- the load-time check and the build agree on what a fault can act on -------------------------


@pytest.mark.parametrize(
    "combo",
    [
        dict(policy="onboard", perception_source="oracle", localization="ground_truth"),
        dict(policy="connected", perception_source="oracle", localization="ground_truth"),
        dict(policy="connected_cautious", perception_source="oracle", localization="ekf", gnss=True),
        dict(policy="onboard", perception_source="sensors", localization="ground_truth", stereo=False),
        dict(policy="onboard_cautious", perception_source="oracle", localization="ekf_passive"),
    ],
)
def test_the_scenario_check_names_exactly_the_producers_the_build_places_gates_on(combo, monkeypatch):
    # scenario._fault_targets (load time, so that a bad fault is refused before anything runs)
    # and the build's FaultInjector (which places the gates) must agree for every target.
    combo = dict(combo)
    extra = [
        f"gnss: {{enabled: {str(combo.pop('gnss', False)).lower()}}}",
        f"ego: {{stereo: {{enabled: {str(combo.pop('stereo', True)).lower()}}}}}",
    ]
    s = load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3", [f"{k}: {v}" for k, v in combo.items()] + extra)
    s.faults = [
        FaultConfig(target=t, kind="blackout" if "blackout" in kinds else kinds[0], start_s=1.0)
        for t, kinds in KINDS.items()
    ]
    placed = []
    monkeypatch.setattr(FaultInjector, "check_all_placed", lambda self: placed.append(set(self.placed)))
    build(s)
    assert placed == [_fault_targets(s)]
