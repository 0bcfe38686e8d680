"""SfM track tables: which point is seen in which view, and the observations two views share.

Tracks are given as a flat table of observations, one row per (point, image) pair, the layout of the reference
pipeline's COLMAP reader (``SceneData.track_point``, ``track_image``, ``track_xy``):

- ``track_point`` ``(T,)`` long: index of the 3D point (row of the ``(N, 3)`` point array);
- ``track_image`` ``(T,)`` long: index of the image;
- ``track_xy`` ``(T, 2)``: the keypoint in that image, pixels, centres at ``j + 0.5`` (COLMAP).

A point observed more than once in one image (not produced by COLMAP, but possible in hand-made tables) uses
its first row.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from v2g.errors import ShapeError

__all__ = ["shared_observations", "track_visibility"]


def _check_table(
    track_point: torch.Tensor, track_image: torch.Tensor, track_xy: torch.Tensor | None = None
) -> None:
    T = track_point.shape[0] if track_point.ndim == 1 else -1
    ok = track_point.ndim == 1 and track_image.shape == (T,)
    if track_xy is not None:
        ok = ok and track_xy.shape == (T, 2)
    if not ok:
        raise ShapeError(
            "track_point (T,), track_image (T,) and track_xy (T, 2) must describe the same T observations, "
            "got "
            f"{tuple(track_point.shape)}, {tuple(track_image.shape)}"
            + (f", {tuple(track_xy.shape)}" if track_xy is not None else ""),
            actual=(track_point.shape, track_image.shape),
        )


def track_visibility(
    track_point: torch.Tensor, track_image: torch.Tensor, num_points: int, views: Sequence[int] | torch.Tensor
) -> torch.Tensor:
    """``visible[v, n]``: point ``n`` is observed in image ``views[v]`` (for :func:`sample_sparse_depth`).

    Args:
        track_point: ``(T,)`` point index per observation.
        track_image: ``(T,)`` image index per observation.
        num_points: ``N``, the number of 3D points.
        views: the image indices of the evaluated views, in the order of the depth maps.

    Returns:
        ``(V, N)`` bool.

    Raises:
        ShapeError: the table columns disagree in length.
    """
    _check_table(track_point, track_image)
    views_t = torch.as_tensor(views, dtype=torch.long)
    out = torch.zeros(views_t.numel(), int(num_points), dtype=torch.bool)
    for v, image in enumerate(views_t.tolist()):
        out[v, track_point[track_image == image]] = True
    return out


def shared_observations(
    track_point: torch.Tensor,
    track_image: torch.Tensor,
    track_xy: torch.Tensor,
    src_image: int,
    dst_image: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The tracks observed in both images, with their keypoints (input of :func:`track_reprojection_error`).

    Args:
        track_point: ``(T,)`` point index per observation.
        track_image: ``(T,)`` image index per observation.
        track_xy: ``(T, 2)`` keypoints in pixels.
        src_image: index of the source image.
        dst_image: index of the target image.

    Returns:
        ``(points, uv_src, uv_dst)``: ``(M,)`` point indices in increasing order, ``(M, 2)`` source keypoints,
        ``(M, 2)`` target keypoints (float64).

    Raises:
        ShapeError: the table columns disagree in length.
    """
    _check_table(track_point, track_image, track_xy)

    def first_rows(image: int) -> dict[int, int]:
        rows: dict[int, int] = {}
        for row in torch.nonzero(track_image == image).flatten().tolist():
            rows.setdefault(int(track_point[row]), row)
        return rows

    src, dst = first_rows(src_image), first_rows(dst_image)
    common = sorted(set(src) & set(dst))
    xy = track_xy.to(torch.float64)
    idx_s = torch.tensor([src[p] for p in common], dtype=torch.long)
    idx_d = torch.tensor([dst[p] for p in common], dtype=torch.long)
    return torch.tensor(common, dtype=torch.long), xy[idx_s].reshape(-1, 2), xy[idx_d].reshape(-1, 2)
