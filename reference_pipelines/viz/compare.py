"""Methods side by side on one view: ground truth and each method, rows RGB, depth and depth error.

One depth colour range for every depth panel (1st-99th percentile of all of them together) and one error scale for
every error panel, so colours compare across columns.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .grid import Panel, write_panel_grid
from .maps import DEPTH_CMAP, ERROR_CMAP, depth_error, depth_range

__all__ = ["write_comparison_figure"]


def write_comparison_figure(
    path: str | Path,
    gt_rgb: Any,
    gt_depth: Any,
    methods: Mapping[str, Mapping[str, Any]],
    *,
    units: str = "dataset units",
    error_max: float = 0.2,
    title: str = "",
) -> Any:
    """Write the comparison grid (see the module docstring) to ``path``; returns the figure.

    Args:
        gt_rgb: (3, H, W) ground-truth image in [0, 1].
        gt_depth: (H, W) ground-truth z (0 = none), or None (then no error row).
        methods: ``{column title: {"rgb": (3, H, W), "depth": (H, W), "alpha": (H, W) or absent}}``.
        units: depth units for the colour bars; error_max: the top of the error scale (AbsRel).
    """
    depths = [m["depth"] for m in methods.values()] + ([gt_depth] if gt_depth is not None else [])
    lo, hi = depth_range(*depths)
    label = f"depth ({units})"
    rgb_row: list[Panel | None] = [Panel(gt_rgb, "ground truth")]
    rgb_row += [Panel(m["rgb"], name) for name, m in methods.items()]
    depth_row: list[Panel | None] = [
        Panel(gt_depth, "depth_gt", DEPTH_CMAP, lo, hi, label) if gt_depth is not None else None
    ]
    depth_row += [
        Panel(m["depth"], f"{name} depth", DEPTH_CMAP, lo, hi, label) for name, m in methods.items()
    ]
    rows: list[list[Panel | None]] = [rgb_row, depth_row]
    if gt_depth is not None:
        err_row: list[Panel | None] = [None]
        for name, m in methods.items():
            err = depth_error(m["depth"], gt_depth, m.get("alpha"))
            mean = f" (AbsRel {float(np.nanmean(err)):.3f})" if np.isfinite(err).any() else ""
            err_row.append(Panel(err, f"{name} error{mean}", ERROR_CMAP, 0.0, error_max, "|d - d_gt| / d_gt"))
        rows.append(err_row)
    return write_panel_grid(path, rows, row_labels=["RGB", "depth", "depth error"], suptitle=title)
