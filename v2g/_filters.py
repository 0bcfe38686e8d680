"""Separable stride-1 box sums and binary dilations for the trust gates.

PyTorch's CPU ``avg_pool2d`` / ``max_pool2d`` at stride 1 cost ~7 ms each on a 480 x 720 map (they are not
vectorised for this case); the small windows of the gates are a few shifted adds or ORs per axis instead, exact for
sums of the same terms (up to float summation order).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["box_sum", "dilate"]


def _shifted(x: torch.Tensor, radius: int, dim: int, fill: float | bool, combine: str) -> torch.Tensor:
    """Combine each element with its ``radius`` neighbours on both sides along ``dim`` (outside: ``fill``); at
    ``radius`` 0 the input itself is returned."""
    if radius == 0:
        return x
    pad = [0, 0, 0, 0]
    pad[2 * (3 - dim)], pad[2 * (3 - dim) + 1] = radius, radius
    if x.dtype == torch.bool:
        padded = F.pad(x.to(torch.uint8), pad, value=int(fill)).bool()
    else:
        padded = F.pad(x, pad, value=float(fill))
    n = x.shape[dim]
    parts = [padded.narrow(dim, k, n) for k in range(2 * radius + 1)]
    out = parts[0] | parts[1] if combine == "or" else parts[0] + parts[1]  # a new tensor: no clone needed
    for part in parts[2:]:
        if combine == "or":
            out |= part
        else:
            out += part
    return out


def box_sum(x: torch.Tensor, window: int) -> torch.Tensor:
    """Sum over the ``window`` x ``window`` box around each pixel of a (B, C, H, W) float map, zeros outside (the
    same as ``window**2 * avg_pool2d(x, window, 1, window // 2, count_include_pad=True)``); ``window`` odd."""
    r = window // 2
    return _shifted(_shifted(x, r, 3, 0.0, "add"), r, 2, 0.0, "add")


def dilate(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """Binary dilation of a (B, C, H, W) bool map by a (2 radius + 1)-square (Chebyshev distance <= radius)."""
    return _shifted(_shifted(mask, radius, 3, False, "or"), radius, 2, False, "or")
