"""Where lbdrake's files are, and how package://lbdrake/... URIs resolve."""

from __future__ import annotations

from pathlib import Path

from pydrake.multibody.parsing import PackageMap

REPO_ROOT = Path(__file__).resolve().parents[1]
MODELS_DIR = REPO_ROOT / "models"
DIAGRAMS_DIR = REPO_ROOT / "diagrams"
_PREFIX = "package://lbdrake/"


def add_lbdrake_package(package_map: PackageMap) -> None:
    if not package_map.Contains("lbdrake"):
        package_map.Add("lbdrake", str(MODELS_DIR))


def resolve_model_uri(uri: str) -> Path:
    """Returns the file behind ``package://lbdrake/x.sdf`` (or a plain path); raises
    FileNotFoundError naming the URI when it does not exist."""
    if uri.startswith(_PREFIX):
        path = MODELS_DIR / uri[len(_PREFIX):]
    elif uri.startswith("package://"):
        raise FileNotFoundError(f"only package://lbdrake/ models are known, got '{uri}'")
    else:
        path = Path(uri)
    if not path.is_file():
        raise FileNotFoundError(f"model file '{uri}' not found ({path})")
    return path


def absolute_model_uri(uri: str, base: Path | None = None) -> str:
    """``uri`` unchanged if it is a ``package://`` URI or an absolute path; a plain relative
    path made absolute from ``base`` (a scenario file's folder) or else the current directory,
    so that a scenario file written elsewhere names the same model."""
    if uri.startswith("package://") or Path(uri).is_absolute():
        return uri
    return str((base or Path.cwd()) / uri)
