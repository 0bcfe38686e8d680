"""The frame pairs of a clip: which pairs V2G may draw, which rank owns them, and the seed of each step's draw.

A pair (i, j) of one clip is drawable when the temporal stride ``|j - i|`` is allowed and the cameras moved:
    - *zero baseline*: centres closer than ``min_baseline`` and rotation below ``min_rotation`` (the same pose twice);
    - *rotation only*: centres closer than ``min_baseline`` but rotated. Such a flow does not depend on depth, so the
      V2G gradient is exactly zero: the pair is not drawn and never counts towards the warm-up.
    - *axial* (:func:`epipole_extent`, ``V2GConfig.axial_extent``): the camera moves so much along its viewing
      direction that the focus of expansion lies inside the frame. Around it the flow has no parallax and the motion is
      a zoom, where the teacher was measured least reliable (``docs/core.md``): with the rule on (opt-in), the pair is
      not drawn either.

Under DDP each rank owns a disjoint shard of a clip's pairs (both directions of a pair together, since one teacher call
gives both), computes only their teacher flows and draws only among them: no collective is ever needed.
"""

from __future__ import annotations

import zlib

import torch

from v2g.cameras import Cameras, perspective_divide

__all__ = [
    "MIN_ROTATION",
    "distributed_rank",
    "drawable_pairs",
    "epipole_extent",
    "relative_motion",
    "shard_owner",
    "step_seed",
]

MIN_ROTATION = 1e-6
"""Rotations below this many radians count as none (zero baseline when the centres also coincide)."""


def relative_motion(
    cameras: Cameras, index_a: list[int], index_b: list[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Centre distance and rotation angle between cameras ``index_a[k]`` and ``index_b[k]``, in float64.

    The angle is ``atan2(|axis(R - R^T)| / 2, (tr R - 1) / 2)`` of the relative rotation R: unlike ``arccos`` of the
    trace, whose floor is about sqrt(float32 eps) = 3e-4 rad for duplicated float32 poses, it is exact near zero.

    Returns:
        distance: (K,) world units; angle: (K,) radians in [0, pi].
    """
    cams = cameras.to(dtype=torch.float64)
    ia, ib = torch.as_tensor(index_a, dtype=torch.long), torch.as_tensor(index_b, dtype=torch.long)
    w2c, c2w = cams.w2c.cpu(), cams.c2w.cpu()
    rel = w2c[ib, :3, :3] @ c2w[ia, :3, :3]
    skew = rel - rel.transpose(1, 2)
    sin = 0.5 * torch.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], dim=1).norm(dim=1)
    cos = 0.5 * (rel.diagonal(dim1=1, dim2=2).sum(dim=1) - 1.0)
    distance = (c2w[ia, :3, 3] - c2w[ib, :3, 3]).norm(dim=1)
    return distance, torch.atan2(sin, cos)


def epipole_extent(cameras: Cameras, index_a: list[int], index_b: list[int]) -> torch.Tensor:
    """How far from the image centre each pair's epipole lies, in half-images, in the frame where it lies nearer.

    The epipole of camera ``a`` is the image of camera ``b``'s centre, ``e = K_a (R_a C_b + t_a)`` (the offset ``b`` of
    :meth:`Cameras.pair_projection` from b to a), at pixel
    ``(e_x / e_z, e_y / e_z)`` (pixel centres j + 0.5, so the image spans ``[0, W] x [0, H]``): the focus of expansion
    (or, moving backwards, of contraction) of the flow between the two frames. Its extent in a frame is
    ``max(|u - W / 2| / (W / 2), |v - H / 2| / (H / 2))``: at most 1 inside the image, infinite for motion parallel to
    the image plane. Of the two frames' extents the smaller is returned: a pair is axial when either frame has its
    focus of expansion inside.

    Args:
        cameras: the clip's cameras.
        index_a, index_b: the pairs' frame indices (equal lengths).

    Returns:
        (K,) float64 extents (``inf`` where the centres' offset is parallel to both image planes).
    """
    cams = cameras.to(device="cpu", dtype=torch.float64)
    half = torch.tensor([cams.width / 2.0, cams.height / 2.0], dtype=torch.float64)
    extents = []
    for src, dst in ((index_b, index_a), (index_a, index_b)):
        _, e = cams[src].pair_projection(cams[dst])  # (K, 3): the image of src's centre in dst, homogeneous
        # e and -e are the same image point (moving backwards: the focus of contraction); unit length, z >= 0
        e = e / e.norm(dim=1, keepdim=True).clamp_min(torch.finfo(torch.float64).tiny)
        e = torch.where(e[:, 2:] < 0, -e, e)
        # an offset parallel to the image plane (z = 0) has no finite epipole
        pixel, _, finite = perspective_divide(e, min_depth=1e-12)
        extent = ((pixel - half).abs() / half).amax(dim=1)
        extents.append(torch.where(finite[:, 0], extent, torch.full_like(extent, float("inf"))))
    return torch.minimum(*extents)


def drawable_pairs(
    cameras: Cameras, strides: tuple[int, ...], min_baseline: float, min_rotation: float = MIN_ROTATION
) -> tuple[list[tuple[int, int]], int, int]:
    """Forward pairs ``(i, i + stride)`` of a clip that V2G may draw, and how many were left out.

    Returns:
        pairs: in stride order, then frame order.
        zero_baseline: pairs whose cameras coincide.
        rotation_only: pairs whose cameras only rotate (no depth gradient).
    """
    count = len(cameras)
    candidates = [(i, i + s) for s in strides for i in range(count - s)]
    if not candidates:
        return [], 0, 0
    distance, angle = relative_motion(cameras, [a for a, _ in candidates], [b for _, b in candidates])
    still = distance < min_baseline
    zero = still & (angle < min_rotation)
    rotation = still & ~zero
    keep = (~still).tolist()
    return [p for p, k in zip(candidates, keep) if k], int(zero.sum()), int(rotation.sum())


def shard_owner(clip_id: str, position: int, world_size: int) -> int:
    """The rank that owns the ``position``-th drawable pair of ``clip_id``: round robin from a per-clip offset, the
    same on every rank (a stable hash of the id, not Python's salted ``hash``)."""
    return (zlib.crc32(clip_id.encode("utf-8")) + position) % world_size


def distributed_rank() -> tuple[int, int]:
    """``(rank, world_size)`` of the initialised default ``torch.distributed`` group, else ``(0, 1)``."""
    dist = torch.distributed
    if dist.is_available() and dist.is_initialized():
        return int(dist.get_rank()), int(dist.get_world_size())
    return 0, 1


def step_seed(seed: int, rank: int, step: int) -> int:
    """Seed of the draw of ``step`` on ``rank``: a function of the three alone, so any rank's checkpoint (which holds
    ``step``) resumes every rank's draws exactly. SplitMix64-style mixing keeps nearby triples apart."""
    x = (
        seed * 0x9E3779B97F4A7C15 + rank * 0xBF58476D1CE4E5B9 + step * 0x94D049BB133111EB
    ) & 0xFFFFFFFFFFFFFFFF
    x ^= x >> 31
    x = (x * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x ^= x >> 27
    return x & 0x7FFFFFFFFFFFFFFF
