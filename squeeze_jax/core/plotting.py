"""Figures without a display: matplotlib's Agg backend and atomic PNG writes.

Example::

    from squeeze_jax.core.plotting import pyplot, save_figure
    plt = pyplot()
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    save_figure(fig, "line.png")
"""

from __future__ import annotations

import io
from pathlib import Path

from squeeze_jax.core.io import write_bytes

__all__ = ["pyplot", "save_figure"]


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported on first use
    so that importing the library does not load matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, *, dpi: int = 110, close: bool = False) -> Path:
    """Write ``fig`` as a PNG to ``path`` atomically (``core.io.write_bytes``); with
    ``close`` the figure is closed afterwards. Returns ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    if close:
        pyplot().close(fig)
    return write_bytes(path, buf.getvalue())
