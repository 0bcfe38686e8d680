"""Depth-based reprojection and sampling shared by the classical restorer and the artefact simulator.

Convention:
    - depth (B, 1, H, W) camera z, ``<= 0`` = none; K (B, 3, 3) px with pixel centres at j + 0.5; w2c (B, 4,
      4).
    - ``uv`` (B, H, W, 2): continuous pixel coordinates (x right, y down) in the j + 0.5 convention, so pixel
      (i, j) of the source maps to itself under the identity at ``(j + 0.5, i + 0.5)``.
    - Sampling uses ``grid_sample(align_corners=False)`` with ``x_n = 2 u / W - 1`` (architecture.md).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["backproject", "pixel_grid", "reproject", "sample"]


def pixel_grid(height: int, width: int, *, device=None, dtype=torch.float32) -> Tensor:
    """(H, W, 2) pixel-centre coordinates ``(j + 0.5, i + 0.5)``."""
    ys = torch.arange(height, device=device, dtype=dtype) + 0.5
    xs = torch.arange(width, device=device, dtype=dtype) + 0.5
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], -1)


def backproject(depth: Tensor, K: Tensor, w2c: Tensor) -> Tensor:
    """World points (B, H, W, 3) of every pixel centre at its z-depth (garbage where depth <= 0)."""
    B, _, H, W = depth.shape
    pix = pixel_grid(H, W, device=depth.device, dtype=depth.dtype)
    ones = torch.ones_like(pix[..., :1])
    rays = torch.cat([pix, ones], -1).reshape(1, -1, 3) @ torch.linalg.inv(K).transpose(
        1, 2
    )  # (B, HW, 3), z = 1
    Xc = rays * depth.reshape(B, -1, 1)
    R, t = w2c[:, :3, :3], w2c[:, :3, 3]
    Xw = (Xc - t[:, None, :]) @ R  # R^T (Xc - t) with row vectors
    return Xw.reshape(B, H, W, 3)


def reproject(
    depth_src: Tensor, K_src: Tensor, w2c_src: Tensor, K_dst: Tensor, w2c_dst: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Where each source pixel lands in the destination camera.

    Returns:
        ``uv`` (B, H, W, 2) destination pixel coordinates, ``z`` (B, 1, H, W) destination camera z-depth, and
        ``valid`` (B, 1, H, W) bool: source depth > 0, in front of the destination camera.
    """
    B, _, H, W = depth_src.shape
    Xw = backproject(depth_src, K_src, w2c_src).reshape(B, -1, 3)
    Xd = Xw @ w2c_dst[:, :3, :3].transpose(1, 2) + w2c_dst[:, None, :3, 3]
    z = Xd[..., 2]
    proj = Xd @ K_dst.transpose(1, 2)
    uv = proj[..., :2] / z.clamp_min(1e-12)[..., None]
    valid = (depth_src.reshape(B, -1) > 0) & (z > 1e-6) & torch.isfinite(uv).all(-1)
    return uv.reshape(B, H, W, 2), z.reshape(B, 1, H, W), valid.reshape(B, 1, H, W)


def sample(img: Tensor, uv: Tensor, *, mode: str = "bilinear") -> tuple[Tensor, Tensor]:
    """Sample ``img`` (B, C, H', W') at ``uv`` (B, H, W, 2): values (B, C, H, W) and ``inside`` (B, 1, H, W)
    (the coordinate lies within the image: 0 <= u <= W', 0 <= v <= H')."""
    Hs, Ws = img.shape[-2:]
    grid = torch.stack([2 * uv[..., 0] / Ws - 1, 2 * uv[..., 1] / Hs - 1], -1)
    out = F.grid_sample(img, grid.to(img.dtype), mode=mode, padding_mode="border", align_corners=False)
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= Ws) & (uv[..., 1] >= 0) & (uv[..., 1] <= Hs)
    return out, inside[:, None]
