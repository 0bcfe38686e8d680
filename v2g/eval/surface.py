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

from typing import Any

import numpy as np
import torch

from v2g.errors import ConfigError, ShapeError
from v2g.eval.depth_metrics import DEFAULT_MIN_OPACITY
from v2g.eval.fscore import Backend, FScore, crop_to_box, import_open3d, tnt_fscore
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
    tile_voxels: int = 64,
    max_voxels: float = 2e9,
) -> torch.Tensor:
    """Fuse depth maps into a TSDF (open3d ``UniformTSDFVolume`` tiles) and return its zero-crossing points.

    The TSDF lives on one global voxel lattice, stored as cubic tiles of ``tile_voxels`` voxels per side that
    overlap by three voxels; only tiles within the truncation distance of a valid back-projected pixel are
    created (a sparse volume), each is fused from every view whose frustum it touches, and its zero-crossing
    points (open3d's ``extract_point_cloud``: points where the TSDF changes sign between neighbouring voxels)
    are kept where the tile owns them, so the tiles add up to one seamless volume. Memory stays at one tile
    (open3d uses about 48 bytes per voxel, 13 MB at 64^3). open3d 0.20's CPU wheel fused nothing with the
    hashed ``ScalableTSDFVolume`` and left holes with ``t.geometry.VoxelBlockGrid`` when a pixel was wider
    than a voxel, in our tests; the uniform volume was exact.

    Args:
        depth: ``(V, 1, H, W)`` rendered camera z-depth.
        K: ``(V, 3, 3)`` intrinsics (px, centres at ``j + 0.5``).
        w2c: ``(V, 4, 4)`` world-to-camera, OpenCV.
        voxel_length: TSDF voxel edge in world units (``tau / 2`` is a sensible default for the F-score).
        alpha: optional ``(V, 1, H, W)`` opacity; pixels with ``alpha <= min_opacity`` are dropped.
        min_opacity: opacity threshold.
        bounds: optional ``(box_min, box_max)``: only pixels whose back-projection falls in this world box
            create tiles (e.g. the evaluation crop); points outside it may still appear near its faces.
        trunc_voxels: truncation distance in voxels (``sdf_trunc = trunc_voxels * voxel_length``).
        depth_trunc: depths beyond this are dropped (default: none).
        tile_voxels: tile side in voxels (>= 8).
        max_voxels: refuse to fuse more voxels than this in total (a guard against runaway run time).

    Returns:
        ``(M, 3)`` float64 surface points (world units); empty when nothing valid was fused.

    Raises:
        MissingDependencyError: open3d is not installed.
        ShapeError: inconsistent shapes.
        ConfigError: ``voxel_length <= 0``, ``tile_voxels < 8``, or more than ``max_voxels`` voxels needed
            (pass ``bounds`` or a larger ``voxel_length``).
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
    if tile_voxels < 8:
        raise ConfigError(f"tile_voxels must be >= 8, got {tile_voxels}", expected=">= 8", actual=tile_voxels)
    d = depth.detach().to("cpu", torch.float32)
    valid = torch.isfinite(d) & (d > 0)
    if depth_trunc is not None:
        valid &= d <= depth_trunc
    if alpha is not None:
        valid &= alpha.detach().to("cpu") > min_opacity
    d = torch.where(valid, d, torch.zeros_like(d))  # open3d skips depth 0
    points = _valid_points(d, valid, K, w2c)
    if bounds is not None:
        points = crop_to_box(points, *bounds)
    if points.shape[0] == 0:
        return torch.zeros(0, 3, dtype=torch.float64)
    vox, trunc = float(voxel_length), float(trunc_voxels) * float(voxel_length)
    # open3d extracts points only between voxel centres 1 .. T-2 of a tile (not on its outer layers), so tiles
    # overlap by 3 voxels: tile i holds global centres i S .. i S + T - 1 and owns the edges starting at
    # i S + 1 .. i S + S, with S = T - 3; every lattice edge then has exactly one owner.
    stride = tile_voxels - 3
    origin = points.min(dim=0).values - trunc - 2 * vox  # corner of voxel 0 of tile (0, 0, 0)
    # Tiles touched by a valid point or by the truncation band around it (the 8 corners of its band cube),
    # collected offset by offset to keep memory at one (M, 3) index array.
    tile_set: list[torch.Tensor] = []
    for offset in [(0, 0, 0)] + [(i, j, k) for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]:
        lattice = (points + trunc * torch.tensor(offset, dtype=torch.float64) - origin) / vox - 0.5
        tile_set.append(torch.unique(torch.floor((lattice - 1) / stride).to(torch.long).clamp(min=0), dim=0))
    tiles = torch.unique(torch.cat(tile_set), dim=0)
    if tiles.shape[0] * tile_voxels**3 > max_voxels:
        raise ConfigError(
            f"fusing at voxel_length {voxel_length} needs {tiles.shape[0]} tiles of {tile_voxels}^3 voxels "
            f"(more than max_voxels={max_voxels:.3g}); pass bounds (the evaluation crop) or a larger "
            "voxel_length"
        )
    integration = o3d.pipelines.integration
    colour = o3d.geometry.Image(np.zeros((H, W, 3), dtype=np.uint8))  # required by the API, unused (NoColor)
    far = float(d.max()) * 1.001 + 1e-6
    frames = []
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
        frames.append((rgbd, intrinsic, w2c[v].detach().to("cpu", torch.float64).numpy()))
    found = []
    for tile in tiles:
        tile_origin = origin + tile.to(torch.float64) * stride * vox
        volume = integration.UniformTSDFVolume(
            length=tile_voxels * vox,
            resolution=tile_voxels,
            sdf_trunc=trunc,
            color_type=integration.TSDFVolumeColorType.NoColor,
            origin=tile_origin.numpy().reshape(3, 1),
        )
        tile_corners = tile_origin + tile_voxels * vox * _UNIT_CUBE
        for v, (rgbd, intrinsic, extrinsic) in enumerate(frames):
            if _sees_box(tile_corners, K[v], w2c[v], H, W):
                volume.integrate(rgbd, intrinsic, extrinsic)
        p = torch.from_numpy(np.asarray(volume.extract_point_cloud().points, dtype=np.float64).reshape(-1, 3))
        # Keep the points this tile owns (each lattice edge has one owner), so overlaps are not doubled; the
        # 1e-6 absorbs rounding of points that sit on voxel centres.
        node = torch.floor((p - origin) / vox - 0.5 + 1e-6)
        owner = torch.floor((node - 1) / stride).to(torch.long)
        found.append(p[(owner == tile).all(dim=1)])
    return torch.cat(found) if found else torch.zeros(0, 3, dtype=torch.float64)


_UNIT_CUBE = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=torch.float64)


def _sees_box(corners: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor, height: int, width: int) -> bool:
    """Conservative frustum test: False only if the box is certainly invisible (behind or beside the view)."""
    R, t = w2c[:3, :3].to(torch.float64), w2c[:3, 3].to(torch.float64)
    cam = corners @ R.T + t
    if (cam[:, 2] <= 0).all():
        return False
    if (cam[:, 2] <= 0).any():
        return True  # straddles the camera plane: keep
    k = K.to(torch.float64)
    u = k[0, 0] * cam[:, 0] / cam[:, 2] + k[0, 1] * cam[:, 1] / cam[:, 2] + k[0, 2]
    v = k[1, 1] * cam[:, 1] / cam[:, 2] + k[1, 2]
    return not ((u < 0).all() or (u > width).all() or (v < 0).all() or (v > height).all())


def _valid_points(
    depth: torch.Tensor, valid: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor
) -> torch.Tensor:
    """All valid depth pixels (pixel centres ``j + 0.5``) lifted to world points, ``(M, 3)`` float64."""
    V, _, H, W = depth.shape
    jj, ii = torch.meshgrid(
        torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64), indexing="xy"
    )
    uv = torch.stack([jj + 0.5, ii + 0.5], dim=-1).reshape(1, -1, 2).expand(V, -1, -1)
    world = backproject_points(
        uv, depth.to(torch.float64).reshape(V, -1), K.to(torch.float64), w2c.to(torch.float64)
    )
    return world[valid.reshape(V, -1)]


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
        bounds: world box that limits the fusion (see :func:`fuse_tsdf`).
        icp: refine the alignment (open3d).
        init: initial alignment.
        with_scaling: similarity ICP as the toolbox.
        crop_box: optional crop after alignment.
        backend: nearest-neighbour backend.

    Returns:
        :class:`~v2g.eval.fscore.FScore`.

    Raises:
        MissingDependencyError: open3d is not installed (fusion needs it).
        ConfigError: the TSDF would exceed :func:`fuse_tsdf`'s voxel budget.
    """
    points = fuse_tsdf(
        depth,
        K,
        w2c,
        voxel_length=0.5 * tau if voxel_length is None else voxel_length,
        alpha=alpha,
        min_opacity=min_opacity,
        bounds=bounds,
    )
    return tnt_fscore(
        points, gt, tau, icp=icp, init=init, with_scaling=with_scaling, crop_box=crop_box, backend=backend
    )
