"""Versions of lbdrake and the libraries whose numerics decide a result, recorded with every run
and sweep so that a result can be traced to the code that made it."""

from __future__ import annotations

import importlib.metadata as md
import platform

PACKAGES = ("lbdrake", "drake", "open3d-cpu", "opencv-python-headless", "numpy", "dask", "distributed")


def versions() -> dict:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in PACKAGES:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out
