"""Depth-based reprojection and frame sampling for the classical restorer and the artefact simulator.

The geometry is the core's (``v2g.pair_rays``, ``v2g.Cameras.unproject``, ``v2g.pixel_grid``); this module only
adds the destination depth the restorers test visibility with, and a border-clamped sampler for warping whole
frames (``v2g.sample_at`` pads with zeros, which would darken warped image borders).

Convention:
    - depth (B, 1, H, W) camera z, ``<= 0`` = none; cameras are ``v2g.Cameras``.
    - ``uv`` (B, 2, H, W): continuous pixel coordinates (channel 0 = x right, 1 = y down), pixel centres at
      j + 0.5, as ``v2g.pixel_grid``.
    - Sampling uses ``grid_sample(align_corners=False)`` with ``x_n = 2 u / W - 1`` (architecture.md).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

import v2g
from v2g.cameras import perspective_divide

__all__ = ["backproject", "reproject", "sample"]


def backproject(depth: Tensor, cameras: v2g.Cameras) -> Tensor:
    """World points (B, H, W, 3) of every pixel centre at its z-depth (meaningless where depth <= 0)."""
    B, _, H, W = depth.shape
    uv = v2g.pixel_grid(H, W, device=depth.device, dtype=depth.dtype).flatten(2).transpose(1, 2)
    cams = cameras.to(dtype=depth.dtype)
    return cams.unproject(uv.expand(B, -1, -1), depth.reshape(B, -1)).reshape(B, H, W, 3)


def reproject(
    depth_src: Tensor, cameras_src: v2g.Cameras, cameras_dst: v2g.Cameras
) -> tuple[Tensor, Tensor, Tensor]:
    """Where each source pixel lands in the destination camera.

    Returns:
        ``uv`` (B, 2, H, W) destination pixel coordinates, ``z`` (B, 1, H, W) destination camera z-depth, and
        ``valid`` (B, 1, H, W) bool: source depth > 0 and in front of the destination camera.
    """
    q, b = v2g.pair_rays(cameras_src.to(dtype=depth_src.dtype), cameras_dst.to(dtype=depth_src.dtype))
    p = depth_src * q + b  # homogeneous destination pixel, (B, 3, H, W)
    uv, z, in_front = perspective_divide(p, dim=1)  # v2g's one z ~ 0 rule
    valid = (depth_src > 0) & in_front & torch.isfinite(uv).all(1, keepdim=True)
    return uv, z, valid


def sample(img: Tensor, uv: Tensor, *, mode: str = "bilinear") -> tuple[Tensor, Tensor]:
    """Sample ``img`` (B, C, H', W') at ``uv`` (B, 2, H, W), clamping at the border.

    Returns:
        values (B, C, H, W) and ``inside`` (B, 1, H, W): the coordinate lies in [0, W'] x [0, H'].
    """
    Hs, Ws = img.shape[-2:]
    grid = torch.stack([2 * uv[:, 0] / Ws - 1, 2 * uv[:, 1] / Hs - 1], -1)
    out = F.grid_sample(img, grid.to(img.dtype), mode=mode, padding_mode="border", align_corners=False)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= Ws) & (uv[:, 1] >= 0) & (uv[:, 1] <= Hs)
    return out, inside[:, None]
