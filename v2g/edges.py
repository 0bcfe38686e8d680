"""Occlusion boundaries from rendered depth: optical flow is smoothed across them, so the teacher is not trusted there.

A depth edge lies between two 4-neighbours whose depths differ by more than ``rtol`` relative to the nearer one (or
where one of them is empty: depth <= 0 or non-finite, e.g. sky). The band is every pixel within ``radius`` pixels
(Chebyshev distance) of such an edge. The cycle check does not catch this error: a flow smoothed consistently in
both directions passes it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from v2g._filters import dilate
from v2g.errors import ConfigError
from v2g.flow import sample_at

__all__ = ["depth_edge_band", "edge_band_at"]


def depth_edge_band(depth: torch.Tensor, *, rtol: float = 0.1, radius: int = 2) -> torch.Tensor:
    """Pixels within ``radius`` pixels of a depth discontinuity.

    Args:
        depth: (B, 1, H, W) camera z-depth (``<= 0`` or non-finite: empty).
        rtol: relative jump ``|d_a - d_b| / min(d_a, d_b)`` that makes an edge (> 0).
        radius: band half-width in pixels (>= 0; 0 = the edge pixels themselves).

    Returns:
        (B, 1, H, W) bool band (detached). Both pixels of an edge pair belong to it.
    """
    if not rtol > 0 or radius < 0:
        raise ConfigError(f"depth_edge_band: expected rtol > 0 and radius >= 0, got {rtol}, {radius}.")
    with torch.no_grad():
        d = depth.detach().float()
        valid = torch.isfinite(d) & (d > 0)
        d = torch.where(valid, d, torch.zeros_like(d))
        edge = torch.zeros_like(valid)
        for dim in (2, 3):
            a = d.narrow(dim, 0, d.shape[dim] - 1)
            b = d.narrow(dim, 1, d.shape[dim] - 1)
            va = valid.narrow(dim, 0, d.shape[dim] - 1)
            vb = valid.narrow(dim, 1, d.shape[dim] - 1)
            jump = (a - b).abs() > rtol * torch.minimum(a, b)
            pair = (va != vb) | (va & vb & jump)  # one side empty, or a relative jump
            pad_hi = [0, 0, 0, 0]
            pad_lo = [0, 0, 0, 0]
            if dim == 3:
                pad_hi[1], pad_lo[0] = 1, 1
            else:
                pad_hi[3], pad_lo[2] = 1, 1
            edge |= F.pad(pair, pad_hi) | F.pad(pair, pad_lo)
        if radius > 0:
            edge = dilate(edge, radius)
    return edge


def edge_band_at(band: torch.Tensor, landing: torch.Tensor) -> torch.Tensor:
    """The band (B, 1, H', W') read at landing points (B, 2, H, W) (nearest pixel); False outside the image."""
    return sample_at(band.float(), landing, mode="nearest") > 0.5
