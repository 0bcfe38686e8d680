"""Surfaces fused from rendered depths (TSDF, open3d) and the surface F-score of appendix D.

The paper renders the scene from the (normalised) COLMAP views, fuses the valid depth maps into a TSDF and
extracts the zero-crossing surface points as the predicted set. :func:`fuse_tsdf` does that with open3d's TSDF
volume (the maintained implementation; the ``eval`` extra); :func:`surface_fscore` chains it with
:func:`~v2g.eval.fscore.tnt_fscore`.

Convention:
    depth ``(V, 1, H, W)`` camera z; alpha ``(V, 1, H, W)``; ``K`` ``(V, 3, 3)`` px with pixel centres at
    ``j + 0.5``; ``w2c`` ``(V, 4, 4)`` OpenCV. open3d puts pixel centres at integer coordinates, so its
    principal point is ``cx - 0.5, cy - 0.5`` (:func:`open3d_intrinsic`). "Valid" depth: finite, ``> 0``,
    opacity ``> min_opacity`` (the sparse-depth rule); invalid pixels are written as 0, which open3d skips.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from v2g.errors import ConfigError, ShapeError
from v2g.eval.depth_metrics import DEFAULT_MIN_OPACITY
from v2g.eval.fscore import Backend, FScore, import_open3d, tnt_fscore
from v2g.eval.projection import backproject_points

__all__ = ["fuse_tsdf", "open3d_intrinsic", "surface_fscore"]


def open3d_intrinsic(K: torch.Tensor) -> np.ndarray:
    """Our ``K`` in open3d's pixel convention (centres at integers): the principal point moves half a pixel.

    Args:
        K: ``(3, 3)`` px, pixel centres at ``j + 0.5``, zero skew.

    Returns:
        ``(3, 3)`` float64 ``[[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]]`` (open3d's convention).

    Raises:
        ConfigError: ``K`` has a skew term (open3d's pinhole model has none).
    """
    k = K.detach().to("cpu", torch.float64).numpy().copy()
    if k.shape != (3, 3):
        raise ShapeError(f"K must be (3, 3), got {k.shape}", expected=(3, 3), actual=k.shape)
    if abs(float(k[0, 1])) > 1e-9:
        raise ConfigError(f"open3d's pinhole model has no skew; K[0, 1] = {float(k[0, 1])}")
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    return k


def fuse_tsdf(
    depth: torch.Tensor,
    K: torch.Tensor,
    w2c: torch.Tensor,
    *,
    voxel_length: float,
    alpha: torch.Tensor | None = None,
    min_opacity: float = DEFAULT_MIN_OPACITY,
    bounds: tuple[Any, Any] | None = None,
    trunc_voxels: float = 4.0,
    depth_trunc: float | None = None,
    max_resolution: int = 320,
) -> torch.Tensor:
    """Fuse depth maps into a TSDF (open3d ``UniformTSDFVolume``) and return its zero-crossing points.

    The volume is a cube of side ``max(bounds extent) + 2 sdf_trunc`` starting at ``bounds[0] - sdf_trunc``,
    divided into ``ceil(side / voxel_length)`` voxels per axis (memory about ``8 * resolution^3`` bytes).
    open3d's ``extract_point_cloud`` returns the points where the TSDF crosses zero between neighbouring
    voxels. (open3d 0.20's CPU wheel fused nothing with the hashed ``ScalableTSDFVolume`` and left holes with
    ``t.geometry.VoxelBlockGrid`` when a pixel is wider than a voxel, in our tests; the uniform volume was
    exact.)

    Args:
        depth: ``(V, 1, H, W)`` rendered camera z-depth.
        K: ``(V, 3, 3)`` intrinsics (px, centres at ``j + 0.5``).
        w2c: ``(V, 4, 4)`` world-to-camera, OpenCV.
        voxel_length: TSDF voxel edge in world units (``tau / 2`` is a sensible default for the F-score).
        alpha: optional ``(V, 1, H, W)`` opacity; pixels with ``alpha <= min_opacity`` are dropped.
        min_opacity: opacity threshold.
        bounds: ``(box_min, box_max)`` world box to reconstruct (e.g. the evaluation crop); default: the
            bounding box of all valid back-projected depth pixels.
        trunc_voxels: truncation distance in voxels (``sdf_trunc = trunc_voxels * voxel_length``).
        depth_trunc: depths beyond this are dropped (default: none).
        max_resolution: refuse volumes with more voxels per axis than this (raise instead of exhausting
            memory).

    Returns:
        ``(M, 3)`` float64 surface points (world units); empty when nothing valid was fused.

    Raises:
        MissingDependencyError: open3d is not installed.
        ShapeError: inconsistent shapes.
        ConfigError: ``voxel_length <= 0``, or the volume would exceed ``max_resolution`` (pass ``bounds`` or
            a larger ``voxel_length``).
    """
    o3d = import_open3d()
    if depth.ndim != 4 or depth.shape[1] != 1:
        raise ShapeError(f"depth must be (V, 1, H, W), got {tuple(depth.shape)}", actual=depth.shape)
    V, _, H, W = depth.shape
    if K.shape != (V, 3, 3) or w2c.shape != (V, 4, 4):
        raise ShapeError(
            f"K must be ({V}, 3, 3) and w2c ({V}, 4, 4) like depth, got {tuple(K.shape)} and "
            f"{tuple(w2c.shape)}",
            actual=(K.shape, w2c.shape),
        )
    if alpha is not None and alpha.shape != depth.shape:
        raise ShapeError(f"alpha must have the shape of depth {tuple(depth.shape)}, got {tuple(alpha.shape)}")
    if not voxel_length > 0:
        raise ConfigError(
            f"voxel_length must be > 0, got {voxel_length}", expected="> 0", actual=voxel_length
        )
    d = depth.detach().to("cpu", torch.float32)
    valid = torch.isfinite(d) & (d > 0)
    if depth_trunc is not None:
        valid &= d <= depth_trunc
    if alpha is not None:
        valid &= alpha.detach().to("cpu") > min_opacity
    d = torch.where(valid, d, torch.zeros_like(d))  # open3d skips depth 0
    if not valid.any():
        return torch.zeros(0, 3, dtype=torch.float64)
    sdf_trunc = float(trunc_voxels) * float(voxel_length)
    if bounds is None:
        lo, hi = _valid_point_bounds(d, valid, K, w2c)
    else:
        lo, hi = (torch.as_tensor(b, dtype=torch.float64) for b in bounds)
    side = float((hi - lo).max()) + 2 * sdf_trunc
    resolution = max(2, math.ceil(side / voxel_length))
    if resolution > max_resolution:
        raise ConfigError(
            f"a TSDF of voxel_length {voxel_length} over a {side:.4g}-unit cube needs {resolution}^3 voxels, "
            f"more than max_resolution={max_resolution}; pass bounds (the evaluation crop), a larger "
            "voxel_length, or "
            "raise max_resolution (memory about 8 * resolution^3 bytes)"
        )
    integration = o3d.pipelines.integration
    volume = integration.UniformTSDFVolume(
        length=resolution * float(voxel_length),
        resolution=resolution,
        sdf_trunc=sdf_trunc,
        color_type=integration.TSDFVolumeColorType.NoColor,
        origin=(lo - sdf_trunc).numpy().reshape(3, 1),
    )
    colour = o3d.geometry.Image(np.zeros((H, W, 3), dtype=np.uint8))  # required by the API, unused (NoColor)
    far = float(d.max()) * 1.001 + 1e-6
    for v in range(V):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            colour,
            o3d.geometry.Image(np.ascontiguousarray(d[v, 0].numpy())),
            depth_scale=1.0,
            depth_trunc=far,
            convert_rgb_to_intensity=False,
        )
        k = open3d_intrinsic(K[v])  # half-pixel shift of the principal point
        intrinsic = o3d.camera.PinholeCameraIntrinsic(W, H, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
        volume.integrate(rgbd, intrinsic, w2c[v].detach().to("cpu", torch.float64).numpy())
    points = np.asarray(volume.extract_point_cloud().points, dtype=np.float64).reshape(-1, 3)
    return torch.from_numpy(points)


def _valid_point_bounds(
    depth: torch.Tensor, valid: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Axis-aligned bounds ``(3,), (3,)`` of all valid depth pixels lifted to world points."""
    V, _, H, W = depth.shape
    jj, ii = torch.meshgrid(
        torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="xy"
    )
    uv = torch.stack([jj + 0.5, ii + 0.5], dim=-1).reshape(1, -1, 2).expand(V, -1, -1)
    world = backproject_points(
        uv, depth.to(torch.float64).reshape(V, -1), K.to(torch.float64), w2c.to(torch.float64)
    )
    pts = world[valid.reshape(V, -1)]
    return pts.min(dim=0).values, pts.max(dim=0).values


def surface_fscore(
    depth: torch.Tensor,
    K: torch.Tensor,
    w2c: torch.Tensor,
    gt: torch.Tensor,
    tau: float,
    *,
    alpha: torch.Tensor | None = None,
    voxel_length: float | None = None,
    min_opacity: float = DEFAULT_MIN_OPACITY,
    bounds: tuple[Any, Any] | None = None,
    max_resolution: int = 320,
    icp: bool = True,
    init: torch.Tensor | np.ndarray | None = None,
    with_scaling: bool = True,
    crop_box: tuple[Any, Any] | None = None,
    backend: Backend = "auto",
) -> FScore:
    """Surface F-score (appendix D): TSDF-fuse the rendered depths, then the T&T F-score against ``gt``.

    Args:
        depth: ``(V, 1, H, W)`` rendered depths of the evaluation views.
        K: ``(V, 3, 3)`` intrinsics.
        w2c: ``(V, 4, 4)`` world-to-camera.
        gt: ``(M, 3)`` reference points.
        tau: F-score threshold (world units).
        alpha: optional ``(V, 1, H, W)`` opacity for the validity rule.
        voxel_length: TSDF voxel (default ``tau / 2``).
        min_opacity: opacity threshold.
        bounds: world box to fuse (default: the bounds of the valid depth; see :func:`fuse_tsdf`).
        max_resolution: voxel-count guard of :func:`fuse_tsdf`.
        icp: refine the alignment (open3d).
        init: initial alignment.
        with_scaling: similarity ICP as the toolbox.
        crop_box: optional crop after alignment.
        backend: nearest-neighbour backend.

    Returns:
        :class:`~v2g.eval.fscore.FScore`.

    Raises:
        MissingDependencyError: open3d is not installed (fusion needs it).
        ConfigError: the TSDF would exceed ``max_resolution``.
    """
    points = fuse_tsdf(
        depth,
        K,
        w2c,
        voxel_length=0.5 * tau if voxel_length is None else voxel_length,
        alpha=alpha,
        min_opacity=min_opacity,
        bounds=bounds,
        max_resolution=max_resolution,
    )
    return tnt_fscore(
        points, gt, tau, icp=icp, init=init, with_scaling=with_scaling, crop_box=crop_box, backend=backend
    )
