"""A matplotlib Figure on an Agg canvas, for every PNG rig writes (report, study, sweep summary).

No pyplot: no backend selection, GUI checks or global figure state, and a process that only
rejects a bad file never imports matplotlib at all (it is imported when the first figure is made).
"""
from __future__ import annotations

import sys
from typing import Any


def matplotlib_classes() -> tuple[Any, Any]:
    """(Figure, FigureCanvasAgg), imported on first use.

    During the import, ``matplotlib.artist.kwdoc`` is a no-op: it builds the docstring of every
    Artist subclass's ``set()`` (a third of the import's CPU time), and nothing here reads a
    docstring. Drawing does not use it; later imports get the real function. If matplotlib is
    already loaded (a test, ``rig experiment``), this only looks it up."""
    if "matplotlib.figure" not in sys.modules:
        import matplotlib.artist as artist
        kwdoc = getattr(artist, "kwdoc", None)
        if kwdoc is not None:
            artist.kwdoc = lambda *args, **kwargs: ""
        try:
            import matplotlib.figure  # noqa: F401
        finally:
            if kwdoc is not None:
                artist.kwdoc = kwdoc
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    return Figure, FigureCanvasAgg


def new_figure(width: float, height: float, dpi: float, **kwargs: Any) -> Any:
    """A Figure of ``width`` x ``height`` inches with its Agg canvas (``kwargs``: Figure's, e.g. layout)."""
    Figure, FigureCanvasAgg = matplotlib_classes()
    fig = Figure(figsize=(width, height), dpi=dpi, **kwargs)
    FigureCanvasAgg(fig)
    return fig
