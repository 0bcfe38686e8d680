"""Small OpenCV figures for the bench report (matplotlib is not a dependency): line charts and labelled grids.

All functions return ``(H, W, 3)`` uint8 RGB arrays; :func:`v2g.eval.save_png` writes them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

__all__ = ["PALETTE", "colorize_depth", "label_tile", "line_chart", "tile_grid"]

PALETTE = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
]
"""Line colours (RGB), cycled."""

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 5, 10) if m * mag >= raw), default=mag)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step) + 1)]


def line_chart(
    series: Mapping[str, Sequence[tuple[float, float]]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    size: tuple[int, int] = (360, 560),
) -> np.ndarray:
    """A line chart of ``{name: [(x, y), ...]}`` with axes, ticks and a legend.

    Args:
        series: the lines (non-finite points are skipped).
        title, xlabel, ylabel: labels.
        size: ``(H, W)`` in pixels.
    """
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 62, 12, 28, 44
    pts = [(x, y) for s in series.values() for x, y in s if math.isfinite(x) and math.isfinite(y)]
    cv2.putText(img, title, (left, 18), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    if not pts:
        return img
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    x0, x1 = min(xs), max(xs) if max(xs) > min(xs) else min(xs) + 1
    pad = 0.05 * (max(ys) - min(ys) or abs(max(ys)) or 1.0)
    y0, y1 = min(ys) - pad, max(ys) + pad

    def to_px(x: float, y: float) -> tuple[int, int]:
        return (
            int(left + (x - x0) / (x1 - x0) * (w - left - right)),
            int(h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom)),
        )

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for t in _nice_ticks(y0, y1):
        _, py = to_px(x0, t)
        cv2.line(img, (left - 4, py), (left, py), (0, 0, 0), 1)
        cv2.line(img, (left + 1, py), (w - right - 1, py), (230, 230, 230), 1)
        cv2.putText(img, f"{t:.4g}", (2, py + 4), _FONT, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    for t in _nice_ticks(x0, x1):
        px, _ = to_px(t, y0)
        cv2.line(img, (px, h - bottom), (px, h - bottom + 4), (0, 0, 0), 1)
        cv2.putText(img, f"{t:.0f}", (px - 12, h - bottom + 16), _FONT, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 30, h - 8), _FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (left + 4, top + 14), _FONT, 0.42, (90, 90, 90), 1, cv2.LINE_AA)
    for k, (name, s) in enumerate(series.items()):
        colour = PALETTE[k % len(PALETTE)]
        line = [to_px(x, y) for x, y in s if math.isfinite(x) and math.isfinite(y)]
        for a, b in itertools.pairwise(line):
            cv2.line(img, a, b, colour, 2, cv2.LINE_AA)
        for p in line:
            cv2.circle(img, p, 2, colour, -1, cv2.LINE_AA)
        ly = top + 14 + 14 * k
        cv2.line(img, (w - right - 190, ly - 4), (w - right - 172, ly - 4), colour, 2)
        cv2.putText(img, name[:30], (w - right - 168, ly), _FONT, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def colorize_depth(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) uint8 RGB through Turbo on ``[lo, hi]``; invalid (<= 0, non-finite) black."""
    d = np.asarray(depth, np.float64)
    ok = np.isfinite(d) & (d > 0)
    t = np.clip((np.where(ok, d, lo) - lo) / max(hi - lo, 1e-12), 0, 1)
    rgb = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[~ok] = 0
    return rgb


def label_tile(img: np.ndarray, text: str, height: int = 18, min_width: int = 192) -> np.ndarray:
    """``img`` (H, W, 3), enlarged by an integer factor (nearest) to at least ``min_width`` px, with a white
    caption strip on top (the text shrinks to fit)."""
    f = max(1, -(-min_width // img.shape[1]))
    if f > 1:
        img = cv2.resize(img, (img.shape[1] * f, img.shape[0] * f), interpolation=cv2.INTER_NEAREST)
    strip = np.full((height, img.shape[1], 3), 255, np.uint8)
    (tw, _), _ = cv2.getTextSize(text, _FONT, 0.4, 1)
    scale = 0.4 * min(1.0, (img.shape[1] - 6) / max(tw, 1))
    cv2.putText(strip, text, (3, height - 5), _FONT, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([strip, img], 0)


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
