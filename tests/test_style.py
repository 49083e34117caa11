"""The habits of the code base, as CI checks them: ruff's lint and format clean (pyproject's
[tool.ruff]) and mypy clean over the public data and I/O APIs (pyproject's [tool.mypy])."""

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

BIN = Path(sys.executable).parent
CODE = ["lbdrake", "tests", "bench", "scripts", "examples"]


@pytest.mark.parametrize(
    "command",
    [["ruff", "check", *CODE], ["ruff", "format", "--check", *CODE], ["mypy"]],
    ids=["ruff-lint", "ruff-format", "mypy"],
)
def test_the_code_is_clean(command):
    r = subprocess.run([str(BIN / command[0]), *command[1:]], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
