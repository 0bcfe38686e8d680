"""Geometry-induced (student) flow: equation 1 of the paper, and pixel-grid helpers.

Convention:
    Flow is (B, 2, H, W) in pixels, channel 0 = +x (right), channel 1 = +y (down), forward:
    ``p_dst = p_src + flow(p_src)``. Pixel index (i, j) has continuous coordinate (u, v) = (j + 0.5, i + 0.5), and
    sampling uses ``grid_sample(..., align_corners=False)`` with ``x_n = 2 u / W - 1``.
"""

from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as F

from v2g._checks import check_float, check_map, check_same_device, check_spatial
from v2g.cameras import MIN_DEPTH, Cameras, perspective_divide
from v2g.errors import ShapeError

__all__ = [
    "DEFAULT_OCCLUSION_RTOL",
    "geometry_induced_flow",
    "nearest_index",
    "occluded_in_target",
    "pair_rays",
    "pixel_grid",
    "sample_at",
]

#: Relative depth tolerance of the occlusion test: a reprojected point is visible in the target view when its
#: depth there is at most (1 + rtol) times the target render's depth at that pixel. Rendered expected depth is
#: smoothed across silhouettes, so an exact comparison would mark many visible pixels as occluded.
DEFAULT_OCCLUSION_RTOL = 0.05


def pixel_grid(
    height: int, width: int, *, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Continuous coordinates of pixel centres.

    Returns:
        (1, 2, H, W): channel 0 = u = j + 0.5, channel 1 = v = i + 0.5 (COLMAP convention).
    """
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype) + 0.5,
        torch.arange(width, device=device, dtype=dtype) + 0.5,
        indexing="ij",
    )
    return torch.stack([u, v]).unsqueeze(0)


def sample_at(
    image: torch.Tensor, uv: torch.Tensor, *, mode: str = "bilinear", padding: str = "zeros"
) -> torch.Tensor:
    """Samples ``image`` (B, C, H, W) at continuous pixel coordinates ``uv`` (B, 2, H', W').

    Uses ``x_n = 2 u / W - 1`` with ``align_corners=False``, so uv = (j + 0.5, i + 0.5) reads pixel (i, j) exactly.

    Args:
        image: (B, C, H, W).
        uv: (B, 2, H', W') continuous pixel coordinates.
        mode: ``grid_sample`` mode.
        padding: ``"zeros"`` (outside the image the result is 0) or ``"border"`` (the edge pixels extend outward, so
            a point inside the image but within half a pixel of its edge reads the edge, not a blend with 0).

    Returns:
        (B, C, H', W').
    """
    height, width = image.shape[-2:]
    grid = torch.stack([2.0 * uv[:, 0] / width - 1.0, 2.0 * uv[:, 1] / height - 1.0], dim=-1)
    return F.grid_sample(image, grid.to(image.dtype), mode=mode, padding_mode=padding, align_corners=False)


def nearest_index(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Flat integer index of the target pixel that contains each continuous point: the one nearest-pixel rule.

    Pixel (i, j) covers ``[j, j + 1) x [i, i + 1)`` (centre j + 0.5), so a point at ``(u, v)`` inside the image reads
    pixel ``(floor(v), floor(u))``; a point exactly on a pixel edge belongs to the pixel right of / below it. Points
    outside the image get a clamped, safe index (the callers mask them anyway); ``uv`` must be finite.

    Args:
        uv: (B, 2, ...) continuous pixel coordinates in a target image of ``height`` x ``width``.
        height: target height.
        width: target width.

    Returns:
        (B, ...) index into the target flattened to (B * height * width,): batch b reads its own image. Integer
        arithmetic, so exact at any size (a float32 index is not beyond 2**24 pixels): int32 while the flattened
        target has fewer than 2**31 pixels (the cheaper conversion), int64 beyond.
    """
    dtype = torch.int32 if uv.shape[0] * height * width < 2**31 else torch.int64
    # clamp first (so the conversion sees in-range values), then truncation equals floor
    col = uv[:, 0].clamp(0, width - 1).to(dtype)
    row = uv[:, 1].clamp(0, height - 1).to(dtype)
    index = torch.add(col, row, alpha=width)
    if uv.shape[0] > 1:
        offsets = torch.arange(uv.shape[0], device=uv.device, dtype=dtype) * (height * width)
        index += offsets.view(-1, *([1] * (index.ndim - 1)))
    return index


def occluded_in_target(z: torch.Tensor, seen: torch.Tensor, rtol: float) -> torch.Tensor:
    """The occlusion rule of M^G: a point with target-camera depth ``z`` is occluded when the target's depth ``seen``
    at its pixel (:func:`nearest_index`) is valid and closer: ``seen > 0`` and ``z > (1 + rtol) seen``.

    Target depth ``<= 0`` (empty), ``+inf`` or NaN occludes nothing: both comparisons are False for NaN, so no
    sanitising pass is needed.
    """
    return (seen > 0) & (z > seen * (1.0 + rtol))


def compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype the geometry runs in: float64 stays, anything else (fp32, bf16, fp16) runs in float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def full_precision(device: torch.device) -> contextlib.AbstractContextManager[None]:
    """Disables autocast on ``device`` for the geometry: pixel coordinates up to 720 are not exact in bf16."""
    try:
        if not torch.is_autocast_enabled(device.type):  # the common case: nothing to disable, no context cost
            return contextlib.nullcontext()
        return torch.autocast(device_type=device.type, enabled=False)
    except (
        RuntimeError,
        TypeError,
    ):  # a device type without autocast, or a torch without the per-device query
        return (
            torch.autocast(device_type=device.type, enabled=False)
            if device.type in ("cpu", "cuda")
            else contextlib.nullcontext()
        )


def _pair_projection(cameras_src: Cameras, cameras_dst: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
    """M = K_dst R K_src^-1 (B, 3, 3) and b = K_dst t (B, 3) for the relative pose [R | t] = T_dst T_src^-1.

    A source pixel p with depth d then projects to homogeneous ``d M [p, 1] + b`` in the target image
    (:meth:`Cameras.pair_projection`).
    """
    return cameras_src.pair_projection(cameras_dst)


def homogeneous_grid(
    height: int, width: int, *, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """(1, 3, H*W) homogeneous pixel centres ``[u, v, 1]`` (see :func:`pixel_grid`)."""
    grid = pixel_grid(height, width, device=device, dtype=dtype)
    return torch.cat([grid, torch.ones_like(grid[:, :1])], dim=1).flatten(2)


def pair_rays(
    cameras_src: Cameras, cameras_dst: Cameras, *, homog: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel ``q = M [u, v, 1]`` (B, 3, H, W) and ``b`` (B, 3, 1, 1): a source pixel with depth d lands at the
    homogeneous target point ``d q + b`` (pixel centres of the source image, in the cameras' dtype and device).

    ``homog`` optionally passes a cached :func:`homogeneous_grid` of the source size. Half-precision cameras are
    promoted to float32 (``linalg.inv`` and pixel coordinates need it); the result is then float32.
    """
    batch, height, width = len(cameras_src), cameras_src.height, cameras_src.width
    work = compute_dtype(cameras_src.dtype)
    m, b = _pair_projection(cameras_src.to(dtype=work), cameras_dst.to(dtype=work))
    if homog is None:
        homog = homogeneous_grid(height, width, device=m.device, dtype=m.dtype)
    with full_precision(m.device):
        rays = m @ homog.to(m.dtype)
    return rays.view(batch, 3, height, width), b.view(batch, 3, 1, 1)


def geometry_induced_flow(
    depth_src: torch.Tensor,
    cameras_src: Cameras,
    cameras_dst: Cameras,
    depth_dst: torch.Tensor | None = None,
    *,
    occlusion_rtol: float = DEFAULT_OCCLUSION_RTOL,
    min_depth: float = MIN_DEPTH,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flow from view i to view j induced by depth and known cameras (paper equation 1), and the mask M^G.

    Each source pixel p is back-projected with ``depth_src(p)``, moved by ``T_dst T_src^-1`` and projected with
    ``K_dst``: ``p' = pi_dst(T_dst T_src^-1 pi_src^-1(p, D_src(p)))``, ``flow = p' - p``. Differentiable in
    ``depth_src`` (and in the cameras, should they require grad); ``depth_dst`` only masks and is detached.

    Precision: the geometry runs in float32 (float64 for a float64 depth) with autocast disabled, whatever the depth
    dtype and the autocast state; a bf16 or fp16 depth is accepted and receives its gradient in its own dtype.

    Args:
        depth_src: (B, 1, H, W) camera z-depth of the source views (``<= 0`` or non-finite = invalid).
        cameras_src: B source cameras at H x W.
        cameras_dst: B target cameras (any image size H' x W').
        depth_dst: optional (B, 1, H', W') target z-depth for the occlusion test (detached inside).
        occlusion_rtol: a point is occluded when its target-camera depth exceeds ``(1 + rtol)`` times the target
            depth at the pixel containing p' (:func:`nearest_index`). Target depth ``<= 0``, ``+inf`` or NaN
            occludes nothing (:func:`occluded_in_target`).
        min_depth: points with target-camera depth at or below this are behind the camera.

    Returns:
        flow: (B, 2, H, W) in pixels (float32, or float64 for a float64 depth); zero where invalid.
        valid: (B, 1, H, W) bool M^G: finite positive source depth, in front of the target camera, inside the target
            image ``[0, W') x [0, H')`` and not occluded.

    Raises:
        ShapeError: on wrongly shaped depths or camera batches that do not match.
    """
    fn = "geometry_induced_flow"
    depth_src = check_map(fn, "depth_src", depth_src, 1, hint=" Depth is camera z-depth with one channel.")
    check_float(fn, "depth_src", depth_src)
    batch, _, height, width = depth_src.shape
    if len(cameras_src) != batch or len(cameras_dst) != batch:
        raise ShapeError(
            f"{fn}: expected {batch} source and target cameras for depth_src of batch {batch}, got "
            f"{len(cameras_src)} and {len(cameras_dst)}.",
            expected=batch,
            actual=(len(cameras_src), len(cameras_dst)),
        )
    check_spatial(fn, "depth_src", depth_src, batch, cameras_src.height, cameras_src.width)
    check_same_device(fn, depth_src=depth_src, cameras_src=cameras_src.K, cameras_dst=cameras_dst.K)

    with full_precision(depth_src.device):
        return _geometry_induced_flow(
            depth_src, cameras_src, cameras_dst, depth_dst, occlusion_rtol, min_depth
        )


def _geometry_induced_flow(
    depth_src: torch.Tensor,
    cameras_src: Cameras,
    cameras_dst: Cameras,
    depth_dst: torch.Tensor | None,
    occlusion_rtol: float,
    min_depth: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    fn = "geometry_induced_flow"
    batch, _, height, width = depth_src.shape
    dtype = compute_dtype(depth_src.dtype)
    depth_src = depth_src.to(
        dtype
    )  # differentiable: a half-precision depth gets its gradient in its own dtype
    depth_ok = torch.isfinite(depth_src) & (depth_src > 0)
    depth = torch.where(depth_ok, depth_src, torch.ones_like(depth_src))  # safe values keep gradients finite

    homog = homogeneous_grid(height, width, device=depth.device, dtype=dtype)
    rays, offset = pair_rays(cameras_src.to(dtype=dtype), cameras_dst.to(dtype=dtype), homog=homog)
    grid = homog[:, :2].view(1, 2, height, width)
    proj = depth * rays + offset
    uv, z, in_front = perspective_divide(proj, dim=1, min_depth=min_depth)
    flow = uv - grid

    h_dst, w_dst = cameras_dst.height, cameras_dst.width
    uv_d = uv.detach()
    inside = (uv_d[:, :1] >= 0) & (uv_d[:, :1] < w_dst) & (uv_d[:, 1:] >= 0) & (uv_d[:, 1:] < h_dst)
    valid = depth_ok & in_front & inside
    if depth_dst is not None:
        depth_dst = check_map(fn, "depth_dst", depth_dst, 1)
        check_spatial(fn, "depth_dst", depth_dst, batch, h_dst, w_dst)
        target = depth_dst.detach().to(dtype).reshape(-1)
        seen = target.index_select(0, nearest_index(uv_d, h_dst, w_dst).view(-1)).view_as(z)
        valid = valid & ~occluded_in_target(z.detach(), seen, occlusion_rtol)
    flow = torch.where(valid, flow, torch.zeros_like(flow))
    return flow, valid
