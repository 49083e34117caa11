"""The package's shape, checked: layers without import cycles, short functions, named signal
vectors read by name, a short ``build``. These hold the architecture of docs/architecture.md."""

import ast
import re
import subprocess
import sys

from conftest import REPO

PACKAGE = REPO / "lbdrake"
MAX_FUNCTION_LINES = 80
MAX_BUILD_LINES = 60


def _modules() -> dict:
    mods = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        name = ".".join(p.relative_to(REPO).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    return mods


def import_graph() -> dict:
    """module -> lbdrake modules it imports, anywhere in the file (also inside functions)."""
    mods = _modules()
    graph = {m: set() for m in mods}
    for m, p in mods.items():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            graph[m].update(n for n in names if n in mods and n != m)
    return graph


def find_cycle(graph: dict) -> list | None:
    """A cycle of the directed graph as a list of nodes, or None."""
    state, path = {}, []

    def visit(v):
        state[v] = "open"
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == "open":
                return path[path.index(w) :] + [w]
            if w not in state and (c := visit(w)):
                return c
        state[v] = "done"
        path.pop()
        return None

    for v in sorted(graph):
        if v not in state and (c := visit(v)):
            return c
    return None


def test_cycle_finder_finds_a_known_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_package_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) > 50
    assert find_cycle(graph) is None


def test_blocks_never_import_the_scenario_loader():
    # Configs sit next to (or below) their blocks; only the loader, the builder and the
    # commands above them import lbdrake.scenario.
    allowed = {"lbdrake.scenario", "lbdrake.builder", "lbdrake.cli"}
    importers = {m for m, deps in import_graph().items() if "lbdrake.scenario" in deps}
    above = {m for m in importers if m.startswith(("lbdrake.evaluation.", "lbdrake.sim."))}
    assert importers - allowed - above == set()


def test_every_module_imports_in_a_fresh_interpreter():
    names = sorted(_modules())
    code = "import importlib\n" + "".join(f"importlib.import_module({n!r})\n" for n in names)
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, timeout=300)


def test_the_command_line_and_the_scenario_loader_start_without_loading_open3d():
    """Open3D's package imports its Plotly/Dash viewer (~1.6 s): the modules that use it import
    ``lazy_import.o3d`` (loaded on its first use), so that loading a scenario, checking it and
    ``lbdrake --help`` never pay it. A plain ``import open3d`` anywhere on that path loads it."""
    code = (
        "import sys, lbdrake.cli, lbdrake.scenario\n"
        "from conftest import SCENARIOS\n"
        "lbdrake.scenario.load_scenario(SCENARIOS / 'blind_corner.yaml', 'condition_3')\n"
        "print(sorted(m for m in ('open3d.pybind', 'dash', 'plotly') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO / "tests", capture_output=True, text=True)
    assert out.stdout.strip() == "[]"
    # ... and it loads on its first use.
    code = "import lbdrake.geometry.scene_raycaster as r, sys; r.o3d.t; print('open3d.pybind' in sys.modules)"
    assert (
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.strip()
        == "True"
    )


def _functions():
    for p in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield p.relative_to(REPO), node


def test_no_function_in_the_package_is_longer_than_80_lines():
    long = [
        f"{p}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)"
        for p, n in _functions()
        if n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert long == []


def test_build_is_a_short_sequence_of_stages():
    (build,) = [n for p, n in _functions() if str(p) == "lbdrake/builder.py" and n.name == "build"]
    assert build.end_lineno - build.lineno + 1 <= MAX_BUILD_LINES


# A status/stats vector read by position: `status[0]`, `stats[:, 4]`, `inn[4]`, `diag[5, -1]`,
# `contact[1]` and the like. Their named views are ControllerStatus, V2iStats, EkfInnovation,
# MatcherDiagnostics and Contact.
_POSITIONAL = re.compile(r"\b(status|stats|v2i_stats|inn|innovation|diag|diagnostics|contact)\[\s*(:\s*,\s*)?-?\d")


def test_no_positional_index_into_a_named_vector_outside_its_module():
    hits = []
    for root in (PACKAGE, REPO / "tests", REPO / "bench"):
        for p in sorted(root.rglob("*.py")):
            if p.name == "test_architecture.py":
                continue
            for k, line in enumerate(p.read_text().splitlines(), 1):
                if _POSITIONAL.search(line.split("#")[0]):
                    hits.append(f"{p.relative_to(REPO)}:{k}: {line.strip()}")
    assert hits == []


def test_the_positional_pattern_catches_what_it_should():
    assert _POSITIONAL.search("mode = status[0]") and _POSITIONAL.search("x = inn[4, -1]")
    assert _POSITIONAL.search("stats[:, 4]") and not _POSITIONAL.search("status.mode[3]")


def test_sensors_import_nothing_above_them():
    # Sensors sit below perception, estimation, control and comms (the blocks that read them);
    # messages, geometry and errors sit below the sensors.
    above = (
        "lbdrake.perception",
        "lbdrake.estimation",
        "lbdrake.control",
        "lbdrake.comms",
        "lbdrake.sim",
        "lbdrake.evaluation",
        "lbdrake.builder",
        "lbdrake.scenario",
        "lbdrake.viz",
    )
    bad = {
        m: sorted(d for d in deps if d.startswith(above))
        for m, deps in import_graph().items()
        if m.startswith("lbdrake.sensors.")
    }
    assert {m: d for m, d in bad.items() if d} == {}


def test_the_readme_layout_lists_every_module():
    text = (REPO / "README.md").read_text()
    layout = text[text.index("## Layout") :]
    layout = layout[: layout.index("```", layout.index("```") + 3)]
    missing = [
        str(p.relative_to(PACKAGE))
        for p in sorted(PACKAGE.rglob("*.py"))
        if p.name != "__init__.py" and str(p.relative_to(PACKAGE)) not in layout
    ]
    assert missing == []
    assert "../shared" not in text  # users never see the design workspace
