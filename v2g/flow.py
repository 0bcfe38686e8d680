"""Geometry-induced (student) flow: equation 1 of the paper, and pixel-grid helpers.

Convention:
    Flow is (B, 2, H, W) in pixels, channel 0 = +x (right), channel 1 = +y (down), forward:
    ``p_dst = p_src + flow(p_src)``. Pixel index (i, j) has continuous coordinate (u, v) = (j + 0.5, i + 0.5), and
    sampling uses ``grid_sample(..., align_corners=False)`` with ``x_n = 2 u / W - 1``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from v2g._checks import check_float, check_map, check_same_device, check_spatial
from v2g.cameras import Cameras
from v2g.errors import ShapeError

__all__ = ["DEFAULT_OCCLUSION_RTOL", "geometry_induced_flow", "pair_rays", "pixel_grid", "sample_at"]

#: Relative depth tolerance of the occlusion test: a reprojected point is visible in the target view when its
#: depth there is at most (1 + rtol) times the target render's depth at that pixel. Rendered expected depth is
#: smoothed across silhouettes, so an exact comparison would mark many visible pixels as occluded.
DEFAULT_OCCLUSION_RTOL = 0.05


def pixel_grid(height: int, width: int, *, device: torch.device | str | None = None,
               dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Continuous coordinates of pixel centres.

    Returns:
        (1, 2, H, W): channel 0 = u = j + 0.5, channel 1 = v = i + 0.5 (COLMAP convention).
    """
    v, u = torch.meshgrid(torch.arange(height, device=device, dtype=dtype) + 0.5,
                          torch.arange(width, device=device, dtype=dtype) + 0.5, indexing="ij")
    return torch.stack([u, v]).unsqueeze(0)


def sample_at(image: torch.Tensor, uv: torch.Tensor, *, mode: str = "bilinear") -> torch.Tensor:
    """Samples ``image`` (B, C, H, W) at continuous pixel coordinates ``uv`` (B, 2, H', W').

    Uses ``x_n = 2 u / W - 1`` with ``align_corners=False``, so uv = (j + 0.5, i + 0.5) reads pixel (i, j) exactly.
    Outside the image the result is 0.

    Returns:
        (B, C, H', W').
    """
    height, width = image.shape[-2:]
    grid = torch.stack([2.0 * uv[:, 0] / width - 1.0, 2.0 * uv[:, 1] / height - 1.0], dim=-1)
    return F.grid_sample(image, grid.to(image.dtype), mode=mode, padding_mode="zeros", align_corners=False)


def _pair_projection(cameras_src: Cameras, cameras_dst: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
    """M = K_dst R K_src^-1 (B, 3, 3) and b = K_dst t (B, 3) for the relative pose [R | t] = T_dst T_src^-1.

    A source pixel p with depth d then projects to homogeneous ``d M [p, 1] + b`` in the target image.
    """
    rel = cameras_dst.w2c @ cameras_src.c2w
    rot, trans = rel[:, :3, :3], rel[:, :3, 3]
    m = cameras_dst.K @ rot @ torch.linalg.inv(cameras_src.K)
    b = (cameras_dst.K @ trans.unsqueeze(-1)).squeeze(-1)
    return m, b


def homogeneous_grid(height: int, width: int, *, device: torch.device | str | None = None,
                     dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(1, 3, H*W) homogeneous pixel centres ``[u, v, 1]`` (see :func:`pixel_grid`)."""
    grid = pixel_grid(height, width, device=device, dtype=dtype)
    return torch.cat([grid, torch.ones_like(grid[:, :1])], dim=1).flatten(2)


def pair_rays(cameras_src: Cameras, cameras_dst: Cameras, *, homog: torch.Tensor | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel ``q = M [u, v, 1]`` (B, 3, H, W) and ``b`` (B, 3, 1, 1): a source pixel with depth d lands at the
    homogeneous target point ``d q + b`` (pixel centres of the source image, in the cameras' dtype and device).

    ``homog`` optionally passes a cached :func:`homogeneous_grid` of the source size.
    """
    batch, height, width = len(cameras_src), cameras_src.height, cameras_src.width
    m, b = _pair_projection(cameras_src, cameras_dst)
    if homog is None:
        homog = homogeneous_grid(height, width, device=m.device, dtype=m.dtype)
    return (m @ homog).view(batch, 3, height, width), b.view(batch, 3, 1, 1)


def geometry_induced_flow(
    depth_src: torch.Tensor,
    cameras_src: Cameras,
    cameras_dst: Cameras,
    depth_dst: torch.Tensor | None = None,
    *,
    occlusion_rtol: float = DEFAULT_OCCLUSION_RTOL,
    min_depth: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flow from view i to view j induced by depth and known cameras (paper equation 1), and the mask M^G.

    Each source pixel p is back-projected with ``depth_src(p)``, moved by ``T_dst T_src^-1`` and projected with
    ``K_dst``: ``p' = pi_dst(T_dst T_src^-1 pi_src^-1(p, D_src(p)))``, ``flow = p' - p``. Differentiable in
    ``depth_src`` (and in the cameras, should they require grad); ``depth_dst`` only masks and is detached.

    Args:
        depth_src: (B, 1, H, W) camera z-depth of the source views (``<= 0`` or non-finite = invalid).
        cameras_src: B source cameras at H x W.
        cameras_dst: B target cameras (any image size H' x W').
        depth_dst: optional (B, 1, H', W') target z-depth for the occlusion test (detached inside).
        occlusion_rtol: a point is occluded when its target-camera depth exceeds ``(1 + rtol)`` times the target
            depth sampled (nearest pixel) at p'. Target pixels with invalid depth occlude nothing.
        min_depth: points with target-camera depth at or below this are behind the camera.

    Returns:
        flow: (B, 2, H, W) in pixels; arbitrary (but finite) where invalid.
        valid: (B, 1, H, W) bool M^G: finite positive source depth, in front of the target camera, inside the target
            image ``[0, W') x [0, H')`` and not occluded.

    Raises:
        ShapeError: on wrongly shaped depths or camera batches that do not match.
    """
    fn = "geometry_induced_flow"
    depth_src = check_map(fn, "depth_src", depth_src, 1,
                          hint=" Depth is camera z-depth with one channel.")
    check_float(fn, "depth_src", depth_src)
    batch, _, height, width = depth_src.shape
    if len(cameras_src) != batch or len(cameras_dst) != batch:
        raise ShapeError(f"{fn}: expected {batch} source and target cameras for depth_src of batch {batch}, got "
                         f"{len(cameras_src)} and {len(cameras_dst)}.", expected=batch,
                         actual=(len(cameras_src), len(cameras_dst)))
    check_spatial(fn, "depth_src", depth_src, batch, cameras_src.height, cameras_src.width)
    check_same_device(fn, depth_src=depth_src, cameras_src=cameras_src.K, cameras_dst=cameras_dst.K)

    dtype = depth_src.dtype
    depth_ok = torch.isfinite(depth_src) & (depth_src > 0)
    depth = torch.where(depth_ok, depth_src, torch.ones_like(depth_src))  # safe values keep gradients finite

    homog = homogeneous_grid(height, width, device=depth.device, dtype=dtype)
    rays, offset = pair_rays(cameras_src.to(dtype=dtype), cameras_dst.to(dtype=dtype), homog=homog)
    grid = homog[:, :2].view(1, 2, height, width)
    proj = depth * rays + offset
    z = proj[:, 2:3]
    in_front = z > min_depth
    safe_z = torch.where(in_front, z, torch.ones_like(z))
    uv = proj[:, :2] / safe_z
    flow = uv - grid

    h_dst, w_dst = cameras_dst.height, cameras_dst.width
    uv_d = uv.detach()
    inside = ((uv_d[:, :1] >= 0) & (uv_d[:, :1] < w_dst) & (uv_d[:, 1:] >= 0) & (uv_d[:, 1:] < h_dst))
    valid = depth_ok & in_front & inside
    if depth_dst is not None:
        depth_dst = check_map(fn, "depth_dst", depth_dst, 1)
        check_spatial(fn, "depth_dst", depth_dst, batch, h_dst, w_dst)
        target = depth_dst.detach().to(dtype)
        target = torch.where(torch.isfinite(target) & (target > 0), target, torch.zeros_like(target))
        seen = sample_at(target, torch.where(valid, uv_d, torch.zeros_like(uv_d)), mode="nearest")
        visible = (seen <= 0) | (z.detach() <= seen * (1.0 + occlusion_rtol))
        valid = valid & visible
    flow = torch.where(valid, flow, torch.zeros_like(flow))
    return flow, valid
