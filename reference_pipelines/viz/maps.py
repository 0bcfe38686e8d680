"""Depth and depth error as pictures: colour-mapped PNGs with a colour bar (units on the bar), and plain image PNGs.

Conventions: depth is camera z (H, W) in the units given (the dataset's, usually); 0 or non-finite means "no value"
and is drawn grey. The depth error is the absolute relative error ``|d - d_gt| / d_gt`` (the AbsRel of the tables,
per pixel), where the ground truth is valid (``d_gt > 0``) and, when an alpha is given, the render is opaque
(alpha > 0.05, the evaluation's opacity rule).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2g.errors import ShapeError

from ..files import atomic_write_bytes
from .figure import new_figure, save_figure

__all__ = [
    "ALPHA_MIN",
    "DEPTH_CMAP",
    "ERROR_CMAP",
    "depth_error",
    "depth_range",
    "draw_map",
    "to_numpy",
    "write_depth_error_png",
    "write_depth_png",
    "write_image_png",
]

DEPTH_CMAP = "turbo"
ERROR_CMAP = "magma"
ALPHA_MIN = 0.05


def to_numpy(x: Any) -> NDArray[np.float32]:
    """A torch tensor or array as a float32 numpy array (detached, on the CPU), leading singleton axes dropped."""
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    a = np.asarray(x, dtype=np.float32)
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    return a


def depth_range(*depths: Any) -> tuple[float, float]:
    """The 1st and 99th percentile of the valid (finite, > 0) values of ``depths`` together: a shared colour range."""
    vals = np.concatenate([d[np.isfinite(d) & (d > 0)] for d in (to_numpy(x).ravel() for x in depths)])
    if vals.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(vals, [1, 99])
    return float(lo), float(max(hi, lo + 1e-6))


def depth_error(depth: Any, depth_gt: Any, alpha: Any = None) -> NDArray[np.float32]:
    """Per-pixel ``|d - d_gt| / d_gt`` (H, W), NaN where it is undefined (see the module docstring)."""
    d, g = to_numpy(depth), to_numpy(depth_gt)
    if d.shape != g.shape:
        raise ShapeError(
            f"depth_error: depth {d.shape} and depth_gt {g.shape} must have the same (H, W).",
            expected=g.shape,
            actual=d.shape,
        )
    valid = np.isfinite(d) & np.isfinite(g) & (g > 0) & (d > 0)
    if alpha is not None:
        valid &= to_numpy(alpha) > ALPHA_MIN
    err = np.full(d.shape, np.nan, dtype=np.float32)
    err[valid] = np.abs(d[valid] - g[valid]) / g[valid]
    return err


def draw_map(
    ax: Any, values: Any, *, cmap: str, vmin: float, vmax: float, label: str, title: str = ""
) -> Any:
    """Draw a scalar map on ``ax`` (no value: grey) with a colour bar labelled ``label``; returns the image."""
    import matplotlib

    a = to_numpy(values).astype(np.float64)
    a = np.where(np.isfinite(a) & (a > 0) if cmap == DEPTH_CMAP else np.isfinite(a), a, np.nan)
    cm = matplotlib.colormaps[cmap].with_extremes(bad="0.6")
    im = ax.imshow(np.ma.masked_invalid(a), cmap=cm, vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    bar = ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    bar.set_label(label, fontsize=8)
    bar.ax.tick_params(labelsize=7)
    return im


def _single_map(path: str | Path, values: Any, title: str, **kw: Any) -> Path:
    a = to_numpy(values)
    h, w = a.shape
    fig = new_figure(max(3.0, 4.5 * w / max(h, 1)), 4.0)
    draw_map(fig.add_subplot(1, 1, 1), a, title=title, **kw)
    return save_figure(fig, path)


def write_depth_png(
    path: str | Path,
    depth: Any,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    units: str = "dataset units",
    title: str = "depth",
) -> Path:
    """Colour-mapped depth (``turbo``; grey where none) with a colour bar in ``units``; range: 1st-99th percentile
    unless given (pass one range for renders and ground truth to compare them)."""
    lo, hi = depth_range(depth) if vmin is None or vmax is None else (vmin, vmax)
    return _single_map(path, depth, title, cmap=DEPTH_CMAP, vmin=lo, vmax=hi, label=f"depth ({units})")


def write_depth_error_png(
    path: str | Path,
    depth: Any,
    depth_gt: Any,
    alpha: Any = None,
    *,
    vmax: float = 0.2,
    title: str = "depth error",
) -> Path:
    """The map of :func:`depth_error` (``magma``, 0 .. ``vmax``, larger values saturate) with a colour bar."""
    err = depth_error(depth, depth_gt, alpha)
    if np.isfinite(err).any():
        title = f"{title} (mean AbsRel {float(np.nanmean(err)):.3f})"
    return _single_map(path, err, title, cmap=ERROR_CMAP, vmin=0.0, vmax=vmax, label="|d - d_gt| / d_gt")


def write_image_png(path: str | Path, image: Any) -> Path:
    """An RGB image (3, H, W) or (H, W, 3) in [0, 1] as an 8-bit PNG, atomically."""
    import cv2

    a = to_numpy(image)
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = a.transpose(1, 2, 0)
    u8 = (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(u8[..., ::-1]))
    if not ok:
        raise ShapeError(f"write_image_png: OpenCV could not encode an image of shape {u8.shape}.")
    atomic_write_bytes(Path(path), buf.tobytes())
    return Path(path)
