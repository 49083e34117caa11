import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DIAGRAMS = REPO / "diagrams"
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
