"""A matplotlib figure without pyplot (no global figure registry, no GUI backend) and its atomic PNG file."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from ..files import atomic_write_bytes

__all__ = ["figure_array", "new_figure", "save_figure"]


def new_figure(width_in: float, height_in: float, dpi: int = 100) -> Any:
    """A ``matplotlib.figure.Figure`` on the Agg canvas, ``width_in`` x ``height_in`` inches."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Any, path: str | Path) -> Path:
    """Render ``fig`` to PNG and write it to ``path`` atomically (mode ``0666 & ~umask``); returns ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def figure_array(fig: Any) -> Any:
    """``fig`` rendered to an (H, W, 3) uint8 RGB array (H, W = its size in inches times its dpi)."""
    import numpy as np

    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
