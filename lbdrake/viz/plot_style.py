"""One plotting style for every figure lbdrake writes (a run's plots.png, a sweep's report,
eval-localization's plots): matplotlib without a display, the same sizes, grid and colours."""

from __future__ import annotations

STYLE = {
    "figure.dpi": 100,
    "savefig.dpi": 110,
    "savefig.bbox": "tight",
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.fontsize": 8,
    "legend.frameon": False,
    "lines.linewidth": 1.4,
}


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display needed) with STYLE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(STYLE)
    return plt
