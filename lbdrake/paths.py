"""Where lbdrake's files are, and how ``package://NAME/...`` URIs resolve.

lbdrake's models (SDFormat, meshes, textures) and scenario files are package data, found through
``importlib.resources`` so that a wheel or a ``pip install git+...`` runs a scenario from any
directory as an editable checkout does. ``package://lbdrake/X`` is a model file ``X`` (the Drake
package ``lbdrake`` is the models folder); ``package://lbdrake/diagrams/X.yaml`` is a shipped
scenario file. A user's own packages are added by name (``--package-path NAME=DIR`` or the
scenario field ``package_paths``) and resolve the same way, for Drake's parser too."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from pydrake.multibody.parsing import PackageMap

from lbdrake.errors import ScenarioError

# A regular (unzipped) package: its resources are files on disk, which Drake's parser needs.
PACKAGE_DIR = Path(str(files("lbdrake")))
MODELS_DIR = PACKAGE_DIR / "models"
DIAGRAMS_DIR = PACKAGE_DIR / "diagrams"
PACKAGE = "lbdrake"
_DIAGRAMS_PREFIX = f"package://{PACKAGE}/diagrams/"

# Users' packages added in this process: name -> folder.
_user_packages: dict[str, Path] = {}


def add_package_path(name: str, folder: str | Path, where: str = "--package-path") -> None:
    """Makes ``package://name/...`` resolve into ``folder`` (for models and scenario files).
    Raises ScenarioError naming ``where`` for a bad name, a missing folder, or a name already
    bound to another folder."""
    if not name or "/" in name or ":" in name:
        raise ScenarioError(f"{where}: '{name}' is not a package name (no '/' or ':')")
    if name == PACKAGE:
        raise ScenarioError(f"{where}: the package name '{PACKAGE}' is lbdrake's own")
    path = Path(folder).expanduser().resolve()
    if not path.is_dir():
        raise ScenarioError(f"{where}: package '{name}': '{folder}' is not a folder")
    known = _user_packages.get(name)
    if known is not None and known != path:
        raise ScenarioError(f"{where}: package '{name}' is already '{known}', not '{path}'")
    _user_packages[name] = path


def parse_package_path(text: str) -> tuple[str, str]:
    """``NAME=DIR`` -> (NAME, DIR); ScenarioError naming the argument otherwise."""
    name, sep, folder = text.partition("=")
    if not sep or not name or not folder:
        raise ScenarioError(f"--package-path: expected NAME=DIR, got '{text}'")
    return name, folder


def add_lbdrake_package(package_map: PackageMap) -> None:
    """Adds lbdrake's models and every user package of this process to a Drake PackageMap."""
    if not package_map.Contains(PACKAGE):
        package_map.Add(PACKAGE, str(MODELS_DIR))
    for name, path in _user_packages.items():
        if not package_map.Contains(name):
            package_map.Add(name, str(path))


def _package_file(uri: str) -> Path:
    name, _, rest = uri[len("package://") :].partition("/")
    if uri.startswith(_DIAGRAMS_PREFIX):
        return DIAGRAMS_DIR / uri[len(_DIAGRAMS_PREFIX) :]
    if name == PACKAGE:
        return MODELS_DIR / rest
    if name in _user_packages:
        return _user_packages[name] / rest
    known = ", ".join([PACKAGE, *_user_packages])
    raise FileNotFoundError(
        f"unknown package '{name}' in '{uri}' (known: {known}; add one with "
        f"--package-path NAME=DIR or the scenario's package_paths)"
    )


def resolve_model_uri(uri: str) -> Path:
    """Returns the file behind ``package://NAME/x`` (or a plain path); raises
    FileNotFoundError naming the URI when it does not exist."""
    path = _package_file(uri) if uri.startswith("package://") else Path(uri)
    if not path.is_file():
        raise FileNotFoundError(f"model file '{uri}' not found ({path})")
    return path


def resolve_scenario_file(uri: str | Path) -> Path:
    """A scenario file given as a path or as ``package://NAME/...`` (e.g.
    ``package://lbdrake/diagrams/blind_corner.yaml``)."""
    text = str(uri)
    if not text.startswith("package://"):
        return Path(text)
    try:
        return _package_file(text)
    except FileNotFoundError as e:
        raise ScenarioError(str(e)) from None


def absolute_model_uri(uri: str, base: Path | None = None) -> str:
    """``uri`` unchanged if it is a ``package://`` URI or an absolute path; a plain relative
    path made absolute from ``base`` (a scenario file's folder) or else the current directory,
    so that a scenario file written elsewhere names the same model."""
    if uri.startswith("package://") or Path(uri).is_absolute():
        return uri
    return str((base or Path.cwd()) / uri)
