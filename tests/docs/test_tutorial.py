"""docs/tutorial.md, run: its files are written into an empty folder, its commands run there
(``lbdrake`` and ``python`` from this checkout's virtualenv), and each must exit 0 and print the
lines the tutorial shows under it, in order (``...``: lines or text left out).

Blocks marked ``console full`` are the long runs: without LBDRAKE_DOCS_FULL=1 their scenario
and ``--set`` arguments are loaded (checked as ``lbdrake run`` would check them) but not
simulated."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

from conftest import REPO

TUTORIAL = REPO / "docs" / "tutorial.md"
BIN = Path(sys.executable).parent
FENCE = re.compile(r"^```([^\n]*)\n(.*?)^```\s*$", re.S | re.M)
RUN_FULL = os.environ.get("LBDRAKE_DOCS_FULL") == "1"


def blocks(text: str):
    """(info string, body) of every fenced block, in order."""
    return [(m.group(1).strip(), m.group(2)) for m in FENCE.finditer(text)]


def files(text: str) -> dict:
    """name -> content of the blocks marked ``title=NAME``."""
    out = {}
    for info, body in blocks(text):
        m = re.search(r"\btitle=(\S+)", info)
        if m:
            out[m.group(1)] = body
    return out


def commands(text: str) -> list:
    """(command, expected output lines, full) of every ``$ `` line of the console blocks."""
    out = []
    for info, body in blocks(text):
        words = info.split()
        if not words or words[0] != "console":
            continue
        for line in body.splitlines():
            if line.startswith("$ "):
                out.append((line[2:], [], "full" in words[1:]))
            elif out and line.strip():
                out[-1][1].append(line)
    return out


def local(command: str) -> str:
    """The command with the checkout's lbdrake and python."""
    word, _, rest = command.partition(" ")
    if word in ("lbdrake", "python"):
        word = str(BIN / word) if word == "lbdrake" else sys.executable
    return f"{word} {rest}"


def _pattern(line: str) -> re.Pattern:
    return re.compile("^" + ".*".join(re.escape(part) for part in line.split("...")) + "$")


def missing_lines(expected: list, printed: str) -> list:
    """The expected lines (``...`` alone: skip; inside a line: any text) not found in order."""
    lines, k, missing = printed.splitlines(), 0, []
    for want in expected:
        if want.strip() == "...":
            continue
        pattern = _pattern(want.rstrip())
        hit = next((i for i in range(k, len(lines)) if pattern.match(lines[i].rstrip())), None)
        if hit is None:
            missing.append(want)
        else:
            k = hit + 1
    return missing


def check_arguments(command: str, folder: Path, monkeypatch) -> None:
    """A long run not simulated: its scenario and --set arguments loaded as lbdrake would."""
    from lbdrake.scenario import load_scenario

    args = shlex.split(command)
    if args[0] != "lbdrake":
        return
    assert args[1] in ("run", "sweep"), command
    file, name = args[2], args[args.index("--scenario") + 1]
    sets = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
    monkeypatch.chdir(folder)
    load_scenario(file, name, sets)


def test_the_tutorial_parses():
    text = TUTORIAL.read_text()
    assert "my_junction.yaml" in files(text)
    cmds = commands(text)
    assert sum(not full for _, _, full in cmds) >= 4 and any(full for _, _, full in cmds)
    assert all(expected or c.startswith("python") for c, expected, _ in cmds if c.startswith("lbdrake run"))


def test_missing_lines_matches_in_order_with_ellipses():
    printed = "a\n  outcome  x\n  simulated 0.50 s in 3.1 s wall\nb"
    assert missing_lines(["a", "...", "  simulated 0.50 s in ..."], printed) == []
    assert missing_lines(["b", "a"], printed) == ["a"]


def test_the_tutorial_commands_run_and_print_what_it_says(tmp_path, monkeypatch):
    text = TUTORIAL.read_text()
    for name, content in files(text).items():
        (tmp_path / name).write_text(content)
    for command, expected, full in commands(text):
        if full and not RUN_FULL:
            check_arguments(command, tmp_path, monkeypatch)
            continue
        done = subprocess.run(
            local(command),
            shell=True,
            cwd=tmp_path,
            capture_output=True,
            text=True,
            executable="/bin/bash",
            timeout=600,
        )
        assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
        assert missing_lines(expected, done.stdout) == [], f"{command}\n{done.stdout}"
