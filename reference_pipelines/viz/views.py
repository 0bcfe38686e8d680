"""The pictures of one evaluated view, as ``render`` and ``eval`` write them::

OUT/rgb/STEM.png            the render
OUT/depth/STEM.png          its depth, colour-mapped with a colour bar (range shared with the ground truth)
OUT/depth_error/STEM.png    |d - d_gt| / d_gt where the ground truth is valid and the render opaque
OUT/gt/rgb/STEM.png         the ground-truth image (when given)
OUT/gt/depth/STEM.png       the ground-truth depth, same colour range as the render's (when given)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .maps import depth_range, write_depth_error_png, write_depth_png, write_image_png

__all__ = ["write_view_pictures"]


def write_view_pictures(
    out: str | Path,
    stem: str,
    rgb: Any,
    depth: Any,
    alpha: Any = None,
    *,
    gt_rgb: Any = None,
    gt_depth: Any = None,
    units: str = "dataset units",
) -> list[Path]:
    """Write the pictures of one view (see the module docstring); returns the files written.

    Args:
        out: the output folder.
        stem: the file stem (the image name without extension).
        rgb: (3, H, W) render in [0, 1]; depth: (H, W) or (1, H, W) camera z; alpha: the render's opacity or None.
        gt_rgb: (3, H, W) ground-truth image or None; gt_depth: ground-truth z (0 = none) or None.
        units: the depth units named on the colour bars.
    """
    out = Path(out)
    files = [write_image_png(out / "rgb" / f"{stem}.png", rgb)]
    lo, hi = depth_range(depth, *([gt_depth] if gt_depth is not None else []))
    files.append(
        write_depth_png(
            out / "depth" / f"{stem}.png",
            depth,
            vmin=lo,
            vmax=hi,
            units=units,
            title=f"{stem}: rendered depth",
        )
    )
    if gt_rgb is not None:
        files.append(write_image_png(out / "gt" / "rgb" / f"{stem}.png", gt_rgb))
    if gt_depth is not None:
        files.append(
            write_depth_png(
                out / "gt" / "depth" / f"{stem}.png",
                gt_depth,
                vmin=lo,
                vmax=hi,
                units=units,
                title=f"{stem}: depth_gt",
            )
        )
        files.append(
            write_depth_error_png(
                out / "depth_error" / f"{stem}.png", depth, gt_depth, alpha, title=f"{stem}: depth error"
            )
        )
    return files
