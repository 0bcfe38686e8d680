"""Surfaces fused from rendered depths (TSDF, open3d) and the surface F-score of appendix D.

The paper renders the scene from the (normalised) COLMAP views, fuses the valid depth maps into a TSDF and extracts
the zero-crossing surface points as the predicted set. :func:`fuse_tsdf` does that with open3d's
``ScalableTSDFVolume`` (the maintained implementation; the ``eval`` extra); :func:`surface_fscore` chains it with
:func:`~v2g.eval.fscore.tnt_fscore`.

Convention:
    depth ``(V, 1, H, W)`` camera z; alpha ``(V, 1, H, W)``; ``K`` ``(V, 3, 3)`` px with pixel centres at
    ``j + 0.5``; ``w2c`` ``(V, 4, 4)`` OpenCV. open3d puts pixel centres at integer coordinates, so its principal
    point is ``cx - 0.5, cy - 0.5`` (:func:`open3d_intrinsic`). "Valid" depth: finite, ``> 0``, opacity
    ``> min_opacity`` (the sparse-depth rule); invalid pixels are written as 0, which open3d skips.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from v2g.errors import ConfigError, ShapeError
from v2g.eval.depth_metrics import DEFAULT_MIN_OPACITY
from v2g.eval.fscore import Backend, FScore, import_open3d, tnt_fscore

__all__ = ["fuse_tsdf", "open3d_intrinsic", "surface_fscore"]


def open3d_intrinsic(K: torch.Tensor, height: int, width: int) -> Any:
    """An ``open3d.camera.PinholeCameraIntrinsic`` equal to our ``K`` (half-pixel shift of the principal point).

    Args:
        K: ``(3, 3)`` px, pixel centres at ``j + 0.5``, zero skew.
        height: image height.
        width: image width.

    Returns:
        The open3d intrinsic.

    Raises:
        MissingDependencyError: open3d is not installed.
        ConfigError: ``K`` has a skew term (open3d's pinhole model has none).
    """
    o3d = import_open3d()
    k = K.detach().to("cpu", torch.float64)
    if abs(float(k[0, 1])) > 1e-9:
        raise ConfigError(f"open3d's pinhole model has no skew; K[0, 1] = {float(k[0, 1])}")
    return o3d.camera.PinholeCameraIntrinsic(
        int(width), int(height), float(k[0, 0]), float(k[1, 1]), float(k[0, 2]) - 0.5, float(k[1, 2]) - 0.5
    )


def fuse_tsdf(
    depth: torch.Tensor,
    K: torch.Tensor,
    w2c: torch.Tensor,
    *,
    voxel_length: float,
    alpha: torch.Tensor | None = None,
    min_opacity: float = DEFAULT_MIN_OPACITY,
    sdf_trunc: float | None = None,
    depth_trunc: float | None = None,
) -> torch.Tensor:
    """Fuse depth maps into a TSDF (open3d ``ScalableTSDFVolume``) and return its zero-crossing points.

    Args:
        depth: ``(V, 1, H, W)`` rendered camera z-depth.
        K: ``(V, 3, 3)`` intrinsics (px, centres at ``j + 0.5``).
        w2c: ``(V, 4, 4)`` world-to-camera, OpenCV.
        voxel_length: TSDF voxel edge in world units (``tau / 2`` is a sensible default for the F-score).
        alpha: optional ``(V, 1, H, W)`` opacity; pixels with ``alpha <= min_opacity`` are dropped.
        min_opacity: opacity threshold.
        sdf_trunc: truncation distance (default ``4 * voxel_length``).
        depth_trunc: depths beyond this are dropped (default: no limit).

    Returns:
        ``(M, 3)`` float64 surface points (world units); empty when nothing valid was fused.

    Raises:
        MissingDependencyError: open3d is not installed.
        ShapeError: inconsistent shapes.
        ConfigError: ``voxel_length <= 0``.
    """
    o3d = import_open3d()
    if depth.ndim != 4 or depth.shape[1] != 1:
        raise ShapeError(f"depth must be (V, 1, H, W), got {tuple(depth.shape)}", actual=depth.shape)
    V, _, H, W = depth.shape
    if K.shape != (V, 3, 3) or w2c.shape != (V, 4, 4):
        raise ShapeError(
            f"K must be ({V}, 3, 3) and w2c ({V}, 4, 4) like depth, got {tuple(K.shape)} and {tuple(w2c.shape)}",
            actual=(K.shape, w2c.shape),
        )
    if alpha is not None and alpha.shape != depth.shape:
        raise ShapeError(f"alpha must have the shape of depth {tuple(depth.shape)}, got {tuple(alpha.shape)}")
    if not voxel_length > 0:
        raise ConfigError(f"voxel_length must be > 0, got {voxel_length}", expected="> 0", actual=voxel_length)
    d = depth.detach().to("cpu", torch.float32)
    valid = torch.isfinite(d) & (d > 0)
    if alpha is not None:
        valid &= alpha.detach().to("cpu") > min_opacity
    d = torch.where(valid, d, torch.zeros_like(d))
    trunc = float(d.max()) + 1.0 if depth_trunc is None else float(depth_trunc)
    volume = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=float(voxel_length),
        sdf_trunc=float(4 * voxel_length if sdf_trunc is None else sdf_trunc),
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
    )
    colour = o3d.geometry.Image(np.zeros((H, W, 3), dtype=np.uint8))  # required by the API, unused (NoColor)
    for v in range(V):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            colour,
            o3d.geometry.Image(np.ascontiguousarray(d[v, 0].numpy())),
            depth_scale=1.0,
            depth_trunc=trunc if math.isfinite(trunc) else 1e30,
            convert_rgb_to_intensity=False,
        )
        extrinsic = w2c[v].detach().to("cpu", torch.float64).numpy()
        volume.integrate(rgbd, open3d_intrinsic(K[v], H, W), extrinsic)
    points = np.asarray(volume.extract_point_cloud().points, dtype=np.float64).reshape(-1, 3)
    return torch.from_numpy(points)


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
        icp: refine the alignment (open3d).
        init: initial alignment.
        with_scaling: similarity ICP as the toolbox.
        crop_box: optional crop after alignment.
        backend: nearest-neighbour backend.

    Returns:
        :class:`~v2g.eval.fscore.FScore`.

    Raises:
        MissingDependencyError: open3d is not installed (fusion needs it).
    """
    points = fuse_tsdf(
        depth, K, w2c, voxel_length=0.5 * tau if voxel_length is None else voxel_length, alpha=alpha,
        min_opacity=min_opacity,
    )
    return tnt_fscore(
        points, gt, tau, icp=icp, init=init, with_scaling=with_scaling, crop_box=crop_box, backend=backend
    )
