"""Optical flow as colour, and the figure of one V2G pair: teacher flow, student (geometry-induced) flow, V2G mask.

Colour code: hue is the direction, saturation the magnitude relative to ``max_magnitude`` (one shared value for the
teacher and the student, so equal colours mean equal flow), white is zero motion; pixels without a value are grey.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from v2g.errors import ShapeError

from .grid import Panel, write_panel_grid
from .maps import to_numpy

__all__ = ["flow_magnitude_max", "flow_to_rgb", "write_flow_mask_figure"]


def _hw2(flow: Any) -> NDArray[np.float32]:
    f = to_numpy(flow)
    if f.ndim != 3 or 2 not in (f.shape[0], f.shape[-1]):
        raise ShapeError(
            f"flow_to_rgb: expected a flow (2, H, W) or (H, W, 2) in pixels, got shape {f.shape}.",
            expected="(2, H, W)",
            actual=f.shape,
        )
    return (
        f.transpose(1, 2, 0) if f.shape[0] == 2 else f
    )  # (2, H, W), the project's layout, wins when ambiguous


def flow_magnitude_max(*flows: Any) -> float:
    """The 99th percentile of the finite flow magnitudes of ``flows`` together (pixels; at least 1e-6)."""
    mags = [np.linalg.norm(_hw2(f), axis=-1).ravel() for f in flows]
    m = np.concatenate(mags)
    m = m[np.isfinite(m)]
    return float(max(np.percentile(m, 99), 1e-6)) if m.size else 1.0


def flow_to_rgb(flow: Any, max_magnitude: float | None = None, valid: Any = None) -> NDArray[np.float32]:
    """Flow (2, H, W) or (H, W, 2) in pixels as an RGB image (H, W, 3) in [0, 1] (see the module docstring)."""
    from matplotlib.colors import hsv_to_rgb

    f = _hw2(flow)
    u, v = f[..., 0], f[..., 1]
    ok = np.isfinite(u) & np.isfinite(v)
    if valid is not None:
        ok &= to_numpy(valid).astype(bool)
    mag = np.hypot(np.where(ok, u, 0), np.where(ok, v, 0))
    scale = max_magnitude if max_magnitude is not None else flow_magnitude_max(f)
    hue = (np.arctan2(-np.where(ok, v, 0), -np.where(ok, u, 0)) / (2 * np.pi) + 0.5) % 1.0
    hsv = np.stack([hue, np.clip(mag / scale, 0, 1), np.ones_like(mag)], axis=-1)
    rgb = hsv_to_rgb(hsv).astype(np.float32)
    rgb[~ok] = 0.6
    return rgb


def write_flow_mask_figure(
    path: str | Path,
    teacher_flow: Any,
    student_flow: Any,
    mask: Any,
    *,
    source: Any = None,
    target: Any = None,
    title: str = "",
) -> Any:
    """One V2G pair as a figure: [source, target,] teacher flow, student flow, their end-point error inside the
    mask, and the V2G mask (1 = supervised). Returns the figure.

    Args:
        teacher_flow, student_flow: (2, H, W) flows in pixels (the teacher's from the restored frames, the student's
            induced by the rendered depth and the cameras).
        mask: (H, W) the V2G mask in [0, 1] (confidence times validity).
        source, target: optional (3, H, W) frames of the pair.
    """
    t, s = _hw2(teacher_flow), _hw2(student_flow)
    m = to_numpy(mask)
    scale = flow_magnitude_max(t, s)
    epe = np.linalg.norm(t - s, axis=-1)
    epe = np.where(m > 0, epe, np.nan)
    top = [
        Panel(x, name) for x, name in ((source, "source frame"), (target, "target frame")) if x is not None
    ]
    row = [
        *top,
        Panel(flow_to_rgb(t, scale), f"teacher flow (max {scale:.1f} px)"),
        Panel(flow_to_rgb(s, scale), "student flow (rendered depth)"),
        Panel(epe, "end-point error in mask", cmap="magma", vmin=0.0, vmax=max(scale / 4, 1e-6), label="px"),
        Panel(m, "V2G mask", cmap="gray", vmin=0.0, vmax=1.0, label="weight"),
    ]
    return write_panel_grid(path, [row], suptitle=title)
