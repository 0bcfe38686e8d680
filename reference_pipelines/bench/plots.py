"""Figures of the bench report as arrays: matplotlib line charts (:mod:`..viz.curves`) and a tile grid.

Both return ``(H, W, 3)`` uint8 RGB arrays (:func:`v2g.eval.save_png` writes them); the report itself writes its
figures with :mod:`..viz` directly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..viz.curves import Chart, draw_lines
from ..viz.figure import figure_array, new_figure

__all__ = ["line_chart", "tile_grid"]


def line_chart(
    series: Mapping[str, Sequence[tuple[float, float]]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    size: tuple[int, int] = (360, 560),
) -> np.ndarray:
    """A line chart of ``{name: [(x, y), ...]}`` (non-finite points skipped) as an ``size`` = ``(H, W)`` image."""
    fig = new_figure(size[1] / 100, size[0] / 100, dpi=100)
    draw_lines(fig.add_subplot(1, 1, 1), Chart(series, title, xlabel, ylabel))
    return figure_array(fig)


def tile_grid(rows: Sequence[Sequence[np.ndarray]], gap: int = 4) -> np.ndarray:
    """Stack tiles row by row (each row's tiles side by side, padded to a common size, white gaps)."""
    h = max(t.shape[0] for r in rows for t in r)
    w = max(t.shape[1] for r in rows for t in r)

    def pad(t: np.ndarray) -> np.ndarray:
        out = np.full((h, w, 3), 255, np.uint8)
        out[: t.shape[0], : t.shape[1]] = t
        return out

    lines = []
    for r in rows:
        cells = []
        for k, t in enumerate(r):
            cells.append(pad(t))
            if k < len(r) - 1:
                cells.append(np.full((h, gap, 3), 255, np.uint8))
        lines.append(np.concatenate(cells, 1))
    width = max(line.shape[1] for line in lines)
    lines = [
        np.pad(line, ((0, 0), (0, width - line.shape[1]), (0, 0)), constant_values=255) for line in lines
    ]
    out = []
    for k, line in enumerate(lines):
        out.append(line)
        if k < len(lines) - 1:
            out.append(np.full((gap, width, 3), 255, np.uint8))
    return np.concatenate(out, 0)
