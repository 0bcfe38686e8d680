"""A labelled grid of panels: RGB images and scalar maps, each map with its own colour bar.

The demo's comparison (rows RGB / depth / depth error, columns ground truth / baseline / +V2G) and the bench's
flow / mask figure are such grids.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .figure import new_figure, save_figure
from .maps import draw_map, to_numpy

__all__ = ["Panel", "write_panel_grid"]


@dataclass
class Panel:
    """One cell of a grid.

    Attributes:
        values: an RGB image (3, H, W) or (H, W, 3) in [0, 1] when ``cmap`` is None, else a scalar map (H, W).
        title: the panel's title.
        cmap, vmin, vmax, label: a scalar map's colour map, range and colour-bar label.
        precoloured: ``values`` is an RGB picture already coloured with ``cmap`` on ``vmin .. vmax`` (e.g. a
            reprojection heat map): drawn as is, with that colour bar.
    """

    values: Any
    title: str = ""
    cmap: str | None = None
    vmin: float = 0.0
    vmax: float = 1.0
    label: str = ""
    precoloured: bool = False


def write_panel_grid(
    path: str | Path,
    rows: Sequence[Sequence[Panel | None]],
    *,
    row_labels: Sequence[str] = (),
    suptitle: str = "",
    panel_inches: float = 3.2,
) -> Any:
    """Draw ``rows`` of panels (None: an empty cell) as one PNG at ``path``; returns the figure (tests read its axes).

    Every scalar map gets a colour bar; ``row_labels`` name the rows on the left.
    """
    import numpy as np

    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    first = next(p for r in rows for p in r if p is not None)
    h, w = to_numpy(first.values).shape[-2:] if first.cmap else _hw(first.values)
    fig = new_figure(panel_inches * n_cols * max(0.6, w / max(h, 1)) + 0.6, panel_inches * n_rows + 0.4)
    for i, row in enumerate(rows):
        for j, panel in enumerate(row):
            ax = fig.add_subplot(n_rows, n_cols, i * n_cols + j + 1)
            if panel is None:
                ax.set_axis_off()
            elif panel.cmap is None or panel.precoloured:
                img = to_numpy(panel.values)
                if img.ndim == 3 and img.shape[0] == 3 and img.shape[-1] != 3:
                    img = img.transpose(1, 2, 0)
                ax.imshow(np.clip(img, 0, 1), interpolation="nearest")
                ax.set_axis_off()
                ax.set_title(panel.title, fontsize=9)
                if panel.precoloured:
                    _colour_bar(ax, panel)
            else:
                draw_map(
                    ax,
                    panel.values,
                    cmap=panel.cmap,
                    vmin=panel.vmin,
                    vmax=panel.vmax,
                    label=panel.label,
                    title=panel.title,
                )
            if j == 0 and i < len(
                row_labels
            ):  # an axis label needs the axis on: keep it, hide frame and ticks
                ax.set_axis_on()
                ax.set_frame_on(False)
                ax.set_xticks([])
                ax.set_yticks([])
                ax.set_ylabel(row_labels[i], fontsize=10)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    save_figure(fig, path)
    return fig


def _hw(image: Any) -> tuple[int, int]:
    a = to_numpy(image)
    return (
        (a.shape[1], a.shape[2])
        if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3
        else (a.shape[0], a.shape[1])
    )


def _colour_bar(ax: Any, panel: Panel) -> None:
    """The colour bar of a pre-coloured panel (its colour map on its range)."""
    import matplotlib
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    sm = ScalarMappable(Normalize(panel.vmin, panel.vmax), matplotlib.colormaps[panel.cmap or "turbo"])
    bar = ax.figure.colorbar(sm, ax=ax, fraction=0.046, pad=0.02)
    bar.set_label(panel.label, fontsize=8)
    bar.ax.tick_params(labelsize=7)
