"""Writes docs/scenario_reference.md from the scenario's config dataclasses (``make docs``).

Every field of ``lbdrake.scenario.Scenario`` and of every dataclass nested in it (directly, in
a list or in a dict) becomes one row: its dotted path (``ego.lidars[].mount.xyz``), its type, its
default, its unit (from the name's suffix: ``_m`` metres, ``_s`` seconds, ``_mps`` m/s, ...), what
the loader accepts, the seed its value comes from when the comment cites one, and the comment
written above (or beside) the field in the source. The accepted values are asked of the code
itself: each field is set to a few probe values (a negative number, zero, a huge number, an
unknown word, an empty list) in an otherwise valid scenario, and every error the scenario
checks raise for that field is listed (without its ", got ..." tail). Nothing here is written
by hand, so the reference cannot drift from the code; tests/docs/test_scenario_reference.py
regenerates it and compares.

    .venv/bin/python scripts/scenario_reference.py            # writes docs/scenario_reference.md
    .venv/bin/python scripts/scenario_reference.py --check    # exit 1 if the file is stale
"""

import argparse
import ast
import copy
import dataclasses as dc
import inspect
import io
import re
import sys
import textwrap
import tokenize
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUTPUT = REPO / "docs" / "scenario_reference.md"

# Units by the field name's suffix (the code's naming convention), longest suffix first.
UNITS = (
    ("_mps2", "m/s²"),
    ("_radps", "rad/s"),
    ("_mps", "m/s"),
    ("_dps", "deg/s"),
    ("_per_s", "1/s"),
    ("_m2", "m²"),
    ("_m", "m"),
    ("_s", "s"),
    ("_hz", "Hz"),
    ("_deg", "deg"),
    ("_rad", "rad"),
    ("_px", "px"),
    ("_ppm", "ppm"),
    ("_g", "g"),
)
SEED = re.compile(r"\b[Ss]eeds? (\d{3})")
# Probe values: what a user might get wrong. No huge integer: a count is not always bounded
# (infrastructure_camera.grid_points: 10**6 asks for 10**12 grid points).
PROBES = {float: (-1.0, 0.0, 1e9), int: (-1, 0), str: ("not-a-value",)}


# --------------------------------------------------------------------------------------------
# What the source says about each field


def field_comments(cls) -> dict:
    """Field name -> the comment lines right above its definition and any comment on its own
    lines, joined; from the class's source."""
    source = textwrap.dedent(inspect.getsource(cls))
    lines = source.splitlines()
    comments = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    (node,) = ast.parse(source).body
    out = {}
    for stmt in node.body:
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        above, k = [], stmt.lineno - 1
        while k >= 1 and lines[k - 1].strip().startswith("#"):
            above.insert(0, comments.get(k, ""))
            k -= 1
        beside = [comments[n] for n in range(stmt.lineno, stmt.end_lineno + 1) if n in comments]
        out[stmt.target.id] = " ".join(t for t in above + beside if t)
    return out


def unit_of(name: str) -> str:
    for suffix, unit in UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def seeds_cited(text: str) -> str:
    return ", ".join(dict.fromkeys(f"seed {n}" for n in SEED.findall(text)))


def type_name(tp) -> str:
    if dc.is_dataclass(tp):
        return tp.__name__
    args = typing.get_args(tp)
    if args:
        return f"{typing.get_origin(tp).__name__}[{', '.join(type_name(a) for a in args)}]"
    return tp.__name__


def default_text(value) -> str:
    if dc.is_dataclass(value):
        return f"{type(value).__name__}()"
    if isinstance(value, list) and value and dc.is_dataclass(value[0]):
        return f"[{len(value)} × {type(value[0]).__name__}]"
    if isinstance(value, str):
        return f'"{value}"' if value == "" or value != value.strip() else value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {default_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(default_text(v) for v in value) + "]"
    return repr(value)


# --------------------------------------------------------------------------------------------
# Walking the dataclasses


@dc.dataclass
class Row:
    path: str  # dotted, lists as [] (ego.lidars[].mount.xyz)
    name: str
    tp: object
    default: object
    doc: str
    section: str = ""  # the section of a nested dataclass


@dc.dataclass
class Section:
    path: str  # "" for the Scenario itself
    cls: type
    rows: list


def _item_dataclass(tp):
    """The dataclass a field holds: itself, a list's item or a dict's value (or None)."""
    if dc.is_dataclass(tp):
        return tp
    for arg in typing.get_args(tp):
        if dc.is_dataclass(arg):
            return arg
    return None


def walk(cls, instance, path: str = "") -> list:
    """The sections of ``cls`` (with the defaults of ``instance``) and of every dataclass below it,
    depth first in field order."""
    hints, docs = typing.get_type_hints(cls), field_comments(cls)
    rows, below = [], []
    for f in dc.fields(cls):
        tp, value = hints[f.name], getattr(instance, f.name)
        sub = f"{path}.{f.name}" if path else f.name
        row = Row(sub, f.name, tp, value, docs.get(f.name, ""))
        item = _item_dataclass(tp)
        if item is not None:
            origin = typing.get_origin(tp)
            if origin is list:
                row.section = sub + "[]"
                element = value[0] if value else item()
            elif origin is dict:
                row.section = sub + ".<key>"
                element = next(iter(value.values())) if value else item()
            else:
                row.section, element = sub, value
            below += walk(item, element, row.section)
        rows.append(row)
    return [Section(path, cls, rows)] + below


# --------------------------------------------------------------------------------------------
# What the checks accept: probe each field in a valid scenario


def probe_base():
    """A valid scenario with one element in every list of configs, so that each field exists at
    index 0: a generated junction, connected, on the sensor stack with the EKF and GNSS, a
    static object, a GNSS zone and a fault."""
    from lbdrake import scenario as sc
    from lbdrake.faults.timeline import FaultConfig
    from lbdrake.sensors.gnss import GnssZone

    s = sc.Scenario(
        world="junction",
        policy="connected",
        perception_source="sensors",
        localization="ekf",
        static_objects=[sc.StaticObjectConfig()],
        faults=[FaultConfig()],
    )
    s.gnss.enabled, s.gnss.zones = True, [GnssZone()]
    s = sc.follow_junction(s)
    check(s)  # raises if the base itself is refused
    return s


def check(s) -> None:
    """The scenario checks, without the placement check (it generates worlds and loads plants;
    what it refuses is a start pose, not a field's value) and the check that every number is
    finite and every rate at most 1000 Hz (it holds for every field; the header says so)."""
    from lbdrake import scenario as sc

    for c in sc._CHECKS:
        if c not in (sc._check_placements, sc._check_numbers):
            c(s)


def _set(s, path: str, value):
    """A copy of scenario ``s`` with the field at dotted ``path`` (lists: element 0) set."""
    s = copy.deepcopy(s)
    parts = path.replace("[]", ".0").split(".")
    node = s
    for part in parts[:-1]:
        node = node[int(part)] if part.isdigit() else getattr(node, part)
    setattr(node, parts[-1], value)
    return s


def _probes(row: Row) -> tuple:
    """(value, how the document writes it) for each probe of ``row``."""
    if row.tp in PROBES:
        if row.tp is str and (row.name in ("name", "model") or "://" in str(row.default) or row.path == "world"):
            return ()  # any name; a model file is checked by loading it
        return tuple((v, f"{v:g}".replace("e+0", "e") if isinstance(v, float) else repr(v)) for v in PROBES[row.tp])
    origin = typing.get_origin(row.tp)
    if origin is list and not _item_dataclass(row.tp):
        return (([], "[]"),)
    if origin is dict and typing.get_args(row.tp)[1] is float:
        return (({"*": -1.0}, "{'*': -1}"), ({"*": 2.0}, "{'*': 2}"))
    return ()


def _why(message: str, index_path: str, value) -> str | None:
    """The reason of a check's error when it names the probed field, without its ', got ...'
    and with the probe value (not an integer 0, a common bound) written as x."""
    m = re.match(r"field '([^']*)': (.*)$", str(message))
    if not m or not (m.group(1) == index_path or m.group(1).startswith(index_path + ".")):
        return None
    why = re.sub(r",? got .*$", "", m.group(2)).strip().rstrip(":")
    if isinstance(value, (int, float, str)) and not (isinstance(value, int) and value == 0):
        texts = {repr(value), str(value) if isinstance(value, str) else repr(value)}
        texts |= {f"{value:g}"} if isinstance(value, float) and abs(value) >= 1e6 else set()
        for text in sorted(texts, key=len, reverse=True):
            why = re.sub(rf"(?<![\w.]){re.escape(text)}(?![\w.])", "x", why)
    return why


def accepted(base, row: Row) -> str:
    """What the checks say about the probe values of ``row``: each reason once, after the probe
    values that gave it."""
    from lbdrake.errors import ScenarioError

    index_path = row.path.replace("[]", "[0]")
    reasons: dict = {}
    for value, label in _probes(row):
        try:
            check(_set(base, row.path, value))
        except ScenarioError as e:
            why = _why(e, index_path, value)
            if why:
                reasons.setdefault(why, []).append(f"`{label}`")
    return "; ".join(f"{', '.join(labels)}: {why}" for why, labels in reasons.items())


# --------------------------------------------------------------------------------------------
# The document


HEADER = """# Scenario reference

Every field a scenario file (`diagrams/*.yaml`, or your own) can set, generated from the config
dataclasses by `scripts/scenario_reference.py` (`make docs`); `tests/docs/test_scenario_reference.py`
fails when this file and the code disagree. Do not edit it by hand: edit the field's comment in
the source and regenerate.

Columns: the field's dotted path (`[]`: every element of a list, written `agents[0]` in `--set`;
`<key>`: any key of a mapping), its type, its default, its unit (from the name's suffix: `_m`
metres, `_s` seconds, `_mps` m/s, `_mps2` m/s², `_hz` Hz, `_deg` degrees, `_rad` radians,
`_radps` rad/s, `_dps` deg/s, `_px` pixels, `_ppm` parts per million, `_g` multiples of g), what the
loader refuses (the scenario checks' own messages, the value written x, for the probe values
before them: -1, 0 and, for real numbers, 1e9, an unknown word, an empty list, each set alone in a
valid scenario; empty: none of those is refused), the seed the value
comes from where the comment cites one, and the comment beside the field in the source. Every
number must also be finite, and every rate at most 1000 Hz (`lbdrake/scenario.py`). A generated
junction (`world: junction`) sets the rover's path, the hidden approaches and the pole camera's
pose and grid unless the scenario sets them (`follow_junction`). See the [tutorial](tutorial.md)
for a scenario file of your own.
"""


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _row_line(row: Row, base) -> str:
    name = f"`{row.path}`"
    tp = type_name(row.tp)
    if row.section:
        tp = f"[{tp}](#{_anchor(row.section)})"
    cells = (
        name,
        tp,
        f"`{default_text(row.default)}`" if not row.section else default_text(row.default),
        unit_of(row.name),
        accepted(base, row),
        seeds_cited(row.doc),
        row.doc,
    )
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def _anchor(path: str) -> str:
    return re.sub(r"[^a-z0-9 _-]", "", path.lower()).replace(" ", "-")


def render() -> str:
    from lbdrake.scenario import Scenario

    base = probe_base()
    out = [HEADER]
    for section in walk(Scenario, Scenario()):
        title = section.path or "Scenario"
        module = inspect.getsourcefile(section.cls)
        where = Path(module).resolve().relative_to(REPO).as_posix()
        out.append(f"\n## {title}\n")
        out.append(f"`{section.cls.__name__}` in `{where}`.")
        doc = section.cls.__doc__
        if doc and not doc.startswith(section.cls.__name__ + "("):
            out.append(" " + " ".join(inspect.cleandoc(doc).split()))
        out.append(
            "\n\n| field | type | default | unit | refused | seed | description |\n|---|---|---|---|---|---|---|\n"
        )
        out.extend(_row_line(row, base) + "\n" for row in section.rows)
    return "".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the file differs from the code")
    parser.add_argument("--out", type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        stale = not args.out.is_file() or args.out.read_text() != text
        print(f"{args.out}: {'stale: run make docs' if stale else 'up to date'}")
        return 1 if stale else 0
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
