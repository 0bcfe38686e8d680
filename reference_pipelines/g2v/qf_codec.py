"""Compact storage of the Flow-Geometry condition Q^F = [M^D, G^D, F_x, F_y] in the training set.

At the real size Q^F is (49, 4, 480, 720): 135 MB per clip in float16. Every channel lies in a known range
(M^D and G^D in [0, 1]; the normalised flow ``sign(f) sqrt(|f| / s)`` clipped to [-1, 1]), so it is stored
as uint8 codes on a uniform grid over that range and deflate-compressed (numpy's ``.npz``):

    M^D, G^D:  x = code / 255             (step 1/255, error <= 1/510)
    F_x, F_y:  x = code / 127 - 1         (codes 0..254; step 1/127, error <= 1/254; zero flow is exact)

The rendered-view flow, the mask and the gradient map are piecewise smooth, so deflate shrinks the codes
further (measured figures in ``docs/g2v.md``). Decoding is exact on the grid: encode(decode(c)) == c.
"""

from __future__ import annotations

import io

import numpy as np
import torch
from torch import Tensor

from v2g.errors import ShapeError

__all__ = ["CHANNEL_RANGES", "decode_cond", "encode_cond", "quantization_step"]

# (low, high, levels) per Q^F channel: value = low + code * (high - low) / levels.
CHANNEL_RANGES: tuple[tuple[float, float, int], ...] = (
    (0.0, 1.0, 255),
    (0.0, 1.0, 255),
    (-1.0, 1.0, 254),
    (-1.0, 1.0, 254),
)


def quantization_step(channel: int) -> float:
    """The grid step of a Q^F channel (its largest rounding error is half of it)."""
    lo, hi, levels = CHANNEL_RANGES[channel]
    return (hi - lo) / levels


def _grid(channels: int) -> tuple[Tensor, Tensor, Tensor]:
    if channels != len(CHANNEL_RANGES):
        raise ShapeError(
            f"Q^F codec: expected {len(CHANNEL_RANGES)} channels [M^D, G^D, F_x, F_y], got {channels}."
        )
    lo = torch.tensor([r[0] for r in CHANNEL_RANGES], dtype=torch.float64).view(1, -1, 1, 1)
    hi = torch.tensor([r[1] for r in CHANNEL_RANGES], dtype=torch.float64).view(1, -1, 1, 1)
    lv = torch.tensor([r[2] for r in CHANNEL_RANGES], dtype=torch.float64).view(1, -1, 1, 1)
    return lo, hi, lv


def encode_cond(cond: Tensor) -> bytes:
    """Q^F (T, 4, H, W) float -> compressed ``.npz`` bytes of its uint8 codes.

    Raises:
        ShapeError: not (T, 4, H, W).
        ShapeError: a NaN or infinity (a broken condition must not enter the training set).
    """
    if cond.ndim != 4:
        raise ShapeError(f"encode_cond: expected Q^F of shape (T, 4, H, W), got {tuple(cond.shape)}.")
    lo, hi, lv = _grid(cond.shape[1])
    x = cond.detach().cpu().double()
    if not torch.isfinite(x).all():
        raise ShapeError("encode_cond: Q^F holds NaN or infinite values; fix the condition builder's inputs.")
    codes = torch.round((x.clamp(lo, hi) - lo) / (hi - lo) * lv).to(torch.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, codes=codes.numpy())
    return buf.getvalue()


def decode_cond(data: bytes, dtype: torch.dtype = torch.float32) -> Tensor:
    """Compressed codes (from :func:`encode_cond`) -> Q^F (T, 4, H, W) in ``dtype``."""
    with np.load(io.BytesIO(data)) as z:
        codes = torch.from_numpy(z["codes"])
    lo, hi, lv = _grid(codes.shape[1])
    step = ((hi - lo) / lv).float()  # FP32 arithmetic: every grid value round-trips to its code
    return codes.float().mul_(step).add_(lo.float()).to(dtype)
