"""Line charts (test PSNR and AbsRel over iterations, one line per method)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .figure import new_figure, save_figure

__all__ = ["Chart", "draw_lines", "write_line_charts"]


@dataclass
class Chart:
    """One chart: ``series`` ``{name: [(x, y), ...]}`` (non-finite points skipped) and its labels."""

    series: Mapping[str, Sequence[tuple[float, float]]]
    title: str
    xlabel: str
    ylabel: str


def draw_lines(ax: Any, chart: Chart) -> None:
    """Draw ``chart`` on ``ax``: one line with markers per series, grid, legend."""
    for name, pts in chart.series.items():
        xy = [(x, y) for x, y in pts if math.isfinite(x) and math.isfinite(y)]
        ax.plot([p[0] for p in xy], [p[1] for p in xy], marker="o", markersize=3, linewidth=1.5, label=name)
    ax.set_title(chart.title, fontsize=10)
    ax.set_xlabel(chart.xlabel)
    ax.set_ylabel(chart.ylabel)
    ax.grid(True, alpha=0.3)
    if chart.series:
        ax.legend(fontsize=7)


def write_line_charts(
    path: str | Path, charts: Sequence[Chart], *, inches: tuple[float, float] = (5.6, 3.6)
) -> Any:
    """The ``charts`` side by side in one PNG at ``path``; returns the figure."""
    fig = new_figure(inches[0] * len(charts), inches[1])
    for k, chart in enumerate(charts):
        draw_lines(fig.add_subplot(1, len(charts), k + 1), chart)
    save_figure(fig, path)
    return fig
