"""Point projection, bilinear sampling at continuous pixel coordinates, and back-projection.

These helpers are the geometry shared by every metric in :mod:`v2g.eval` (sparse depth, track
reprojection, TSDF fusion checks). They take plain tensors, so they work with any camera container that
exposes ``K`` and ``w2c``; they check their arguments and compute with :mod:`v2g.cameras` (one projection, one
z ≈ 0 rule), marking what is not in front of a camera with NaN, the metrics' "invalid".

Convention:
    - ``K`` ``(V, 3, 3)`` in pixels for the resolution of the map it is used with; the centre of pixel index
      ``j`` is at the continuous coordinate ``j + 0.5`` (COLMAP).
    - ``w2c`` ``(V, 4, 4)`` world-to-camera, OpenCV axes (x right, y down, z forward): ``X_cam = R X_w + t``.
    - pixel coordinates ``uv`` are ``(..., 2)`` continuous ``(u, v)`` = ``(x, y)`` in pixels.
    - maps are ``(V, C, H, W)``; sampling uses ``grid_sample(align_corners=False)`` with ``x_n = 2u/W - 1``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from v2g.cameras import MIN_DEPTH
from v2g.cameras import backproject_points as _backproject
from v2g.cameras import project_points as _project
from v2g.errors import ShapeError

__all__ = ["backproject_points", "inside_image", "project_points", "sample_bilinear"]


def _check_cameras(K: torch.Tensor, w2c: torch.Tensor) -> int:
    if K.ndim != 3 or K.shape[-2:] != (3, 3):
        raise ShapeError(
            f"K must have shape (V, 3, 3), got {tuple(K.shape)}", expected="(V, 3, 3)", actual=K.shape
        )
    if w2c.ndim != 3 or w2c.shape[-2:] != (4, 4):
        raise ShapeError(
            f"w2c must have shape (V, 4, 4), got {tuple(w2c.shape)}", expected="(V, 4, 4)", actual=w2c.shape
        )
    if K.shape[0] != w2c.shape[0]:
        raise ShapeError(
            f"K and w2c must have the same number of views, got {K.shape[0]} and {w2c.shape[0]}",
            expected=K.shape[0],
            actual=w2c.shape[0],
        )
    return int(K.shape[0])


def project_points(
    points: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor, eps: float = MIN_DEPTH
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points into every view.

    Args:
        points: ``(N, 3)`` world points (shared by all views) or ``(V, N, 3)`` per view.
        K: ``(V, 3, 3)`` intrinsics in pixels (pixel centres at ``j + 0.5``).
        w2c: ``(V, 4, 4)`` world-to-camera poses, OpenCV axes.
        eps: points with ``z <= eps`` are not in front of the camera and get ``uv = nan``
            (:data:`v2g.cameras.MIN_DEPTH`, the rule of :class:`v2g.Cameras` and the flow).

    Returns:
        ``(uv, z)``: ``uv`` ``(V, N, 2)`` continuous pixel coordinates, ``z`` ``(V, N)`` camera z-depth (the
        same unit as the world). Points behind the camera keep their (negative) ``z``; their ``uv`` is NaN, so
        they fall outside :func:`inside_image`.

    Example:
        >>> K = torch.tensor([[[10.0, 0, 4], [0, 10, 3], [0, 0, 1]]]); w2c = torch.eye(4)[None]
        >>> uv, z = project_points(torch.tensor([[0.0, 0.0, 2.0]]), K, w2c)
        >>> uv.tolist(), z.tolist()
        ([[[4.0, 3.0]]], [[2.0]])
    """
    V = _check_cameras(K, w2c)
    if points.ndim == 2 and points.shape[-1] == 3:
        points = points.unsqueeze(0).expand(V, -1, -1)
    elif not (points.ndim == 3 and points.shape[0] == V and points.shape[-1] == 3):
        raise ShapeError(
            f"points must have shape (N, 3) or (V={V}, N, 3), got {tuple(points.shape)}",
            expected="(N, 3) or (V, N, 3)",
            actual=points.shape,
        )
    uv, z = _project(points, K, w2c, min_depth=eps)
    uv = torch.where((z > eps)[..., None], uv, torch.full_like(uv, float("nan")))
    return uv, z


def inside_image(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Whether continuous pixel coordinates fall on the image.

    Args:
        uv: ``(..., 2)`` continuous pixel coordinates (pixel ``j`` covers ``[j, j + 1)``).
        height: image height in pixels.
        width: image width in pixels.

    Returns:
        ``(...)`` bool, true where ``0 <= u < W`` and ``0 <= v < H`` (NaN gives false).
    """
    u, v = uv[..., 0], uv[..., 1]
    return (u >= 0) & (u < width) & (v >= 0) & (v < height)


def sample_bilinear(maps: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample maps at continuous pixel coordinates.

    Sampling is ``grid_sample(mode="bilinear", align_corners=False, padding_mode="border")`` with
    ``x_n = 2u/W - 1``, ``y_n = 2v/H - 1``: a coordinate at a pixel centre ``j + 0.5`` returns that pixel
    exactly. Coordinates in the outer half-pixel ring clamp to the border pixel (no blending with zeros);
    coordinates off the image return the border value too, so test :func:`inside_image` separately. A NaN
    neighbour with a non-zero weight makes the sample NaN (treated as invalid by the metrics).

    Args:
        maps: ``(V, C, H, W)`` maps (depth, alpha, ...).
        uv: ``(V, N, 2)`` continuous pixel coordinates.

    Returns:
        ``(V, C, N)`` sampled values, dtype of ``maps`` (``uv`` is cast to it).
    """
    if maps.ndim != 4:
        raise ShapeError(
            f"maps must have shape (V, C, H, W), got {tuple(maps.shape)}",
            expected="(V, C, H, W)",
            actual=maps.shape,
        )
    V, _, H, W = maps.shape
    if uv.ndim != 3 or uv.shape[0] != V or uv.shape[-1] != 2:
        raise ShapeError(
            f"uv must have shape (V={V}, N, 2), got {tuple(uv.shape)}", expected="(V, N, 2)", actual=uv.shape
        )
    uv = uv.to(maps.dtype)
    grid = torch.stack([2.0 * uv[..., 0] / W - 1.0, 2.0 * uv[..., 1] / H - 1.0], dim=-1)
    # grid_sample gives no defined value for NaN coordinates: sample at 0 and put the NaN back afterwards.
    nan = torch.isnan(grid).any(dim=-1)
    grid = torch.nan_to_num(grid, nan=0.0)
    out = F.grid_sample(maps, grid[:, None], mode="bilinear", padding_mode="border", align_corners=False)[
        :, :, 0
    ]
    return torch.where(nan[:, None, :], torch.full_like(out, float("nan")), out)


def backproject_points(
    uv: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor
) -> torch.Tensor:
    """Lift pixels with known camera z-depth to world points.

    Args:
        uv: ``(V, N, 2)`` continuous pixel coordinates (pixel centres at ``j + 0.5``).
        depth: ``(V, N)`` camera z-depth (not ray length).
        K: ``(V, 3, 3)`` intrinsics in pixels.
        w2c: ``(V, 4, 4)`` world-to-camera poses, OpenCV axes.

    Returns:
        ``(V, N, 3)`` world points; the inverse of :func:`project_points` for ``depth > 0``.
    """
    V = _check_cameras(K, w2c)
    if uv.ndim != 3 or uv.shape[0] != V or uv.shape[-1] != 2:
        raise ShapeError(
            f"uv must have shape (V={V}, N, 2), got {tuple(uv.shape)}", expected="(V, N, 2)", actual=uv.shape
        )
    if depth.shape != uv.shape[:-1]:
        raise ShapeError(
            f"depth must have shape {tuple(uv.shape[:-1])} to match uv, got {tuple(depth.shape)}",
            expected=tuple(uv.shape[:-1]),
            actual=depth.shape,
        )
    return _backproject(uv, depth, K, w2c)
