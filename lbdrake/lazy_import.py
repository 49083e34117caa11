"""Heavy libraries loaded on their first use, so that the commands that never need them start
fast. Open3D's package imports its Plotly/Dash viewer with it, which every command paid at its
start; the ones that never build a diagram (help, the scenario's checks and their errors) no
longer pay it, the others pay it when the diagram's lidar or prior map first uses Open3D."""

from __future__ import annotations

import importlib.util
import sys
import types
import typing


def load_on_first_use(name: str) -> types.ModuleType:
    """``name``'s module, imported on its first attribute access (importlib's LazyLoader) unless
    it is imported already. Bind it with ``name = load_on_first_use(...)`` (or import the name
    bound below), not with an ``import`` statement: on Python 3.11 an ``import`` of a lazy module reads its ``__spec__``,
    which loads it. The first use must not race another thread's (Python 3.11's LazyLoader has
    no lock): lbdrake uses Open3D from one thread per process."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


# Open3D for every module that uses it: ``from lbdrake.lazy_import import o3d``.
if typing.TYPE_CHECKING:
    import open3d as o3d
else:
    o3d = load_on_first_use("open3d")
