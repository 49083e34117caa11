"""Versions of lbdrake and the libraries whose numerics decide a result, recorded with every run
and sweep so that a result can be traced to the code that made it."""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata as md
import platform
from pathlib import Path

PACKAGES = ("lbdrake", "drake", "open3d-cpu", "opencv-python-headless", "numpy", "dask", "distributed")


def versions() -> dict:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in PACKAGES:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    out["lbdrake_source"] = source_hash()
    return out


@functools.cache
def source_hash() -> str:
    """SHA-256 (16 hex digits) of the package's own files (code, models, scenarios): runs with
    the same hash ran the same lbdrake, edits since its version number was last changed
    included. Compiled caches are left out."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts and path.suffix not in (".pyc", ".nbi", ".nbc"):
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]
