"""Deterministic Open3D: its registration, filters and clustering sum over points in parallel,
in an order that varies from run to run; on one thread "same scenario + seed => same result"
holds exactly. Ray casting is per ray and stays parallel."""

from lbdrake.lazy_import import o3d  # Open3D, loaded on its first use


class one_thread:
    """Context manager: Open3D on one thread inside the block."""

    def __enter__(self):
        self._n = o3d.utility.get_max_threads()
        o3d.utility.set_max_threads(1)
        return self

    def __exit__(self, *exc):
        o3d.utility.set_max_threads(self._n)
