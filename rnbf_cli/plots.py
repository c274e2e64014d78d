"""Figures drawn without pyplot.

Why: pyplot keeps process-wide state (its backend, its list of open figures), and choosing the
Agg backend for it would change a notebook's own plots. A `Figure` with its own Agg canvas needs
neither, and is freed like any object.
"""

from __future__ import annotations

from pathlib import Path


def subplots(nrows: int = 1, ncols: int = 1, *, figsize=None, dpi=None, **kw):
    """As `pyplot.subplots`: a figure and its axes, on an Agg canvas of its own."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def save_png(fig, path: Path, **kw) -> Path:
    """Write a figure as PNG atomically (a reader never sees half a file)."""
    from rnbf_cli.io import atomic_path

    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp, format="png", **kw)
    return Path(path)
