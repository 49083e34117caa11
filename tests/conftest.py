import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DIAGRAMS = REPO / "diagrams"  # the production scenarios (only tests about them read these)
# Test-only copies of the scenarios: editing diagrams/ cannot silently change what a test checks.
SCENARIOS = REPO / "tests" / "scenarios"
MODELS = REPO / "models"


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


def chromium_path():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None
