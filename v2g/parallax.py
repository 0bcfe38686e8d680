"""The teacher's parallax: how far from infinity the teacher puts a source pixel, from all of its pairs at once.

A source pixel at inverse depth ``s = 1 / d`` lands at ``pi(q + s b)`` in a target view (``q``, ``b``:
:func:`v2g.flow.pair_rays`); ``s = 0`` is the point at infinity, whose flow no baseline changes. Each pair's teacher
landing ``u`` gives one linear equation in ``s`` (in target pixels, scaled by the homogeneous ``q_z``)::

    c + s a = 0,   c = (q_xy - u q_z) / q_z,   a = (b_xy - u b_z) / q_z

and the weighted least-squares ``s_hat = -sum(w a.c) / sum(w |a|^2)`` over the pairs of one source frame averages
the teacher's noise down. The *parallax* ``P = s_hat sqrt(sum(w |a|^2) / sum(w))`` is the (weighted RMS) distance in
pixels between the landing at ``s_hat`` and the landing at infinity: what the teacher can tell of the pixel's depth.

Where ``P`` is below the teacher's resolution, its flow is that of a point at infinity: it says "far" and nothing
more, and no finite depth of the Gaussians can follow it. Sky is the case in point: the Gaussians that paint it sit
at a few metres, and supervising them towards infinity moves them without ever arriving (``docs/core.md``). The
regularizer takes such pixels out of the loss at step time and keeps them in the reliability's base mass
(``V2GConfig.infinity_parallax_px``, :func:`v2g.reliability.trust_gates`). The statistic reads the teacher alone:
agreement with the current geometry plays no part in it.
"""

from __future__ import annotations

import torch

from v2g._filters import dilate

__all__ = ["far_mask", "teacher_parallax"]


def teacher_parallax(
    landing: torch.Tensor, rays: torch.Tensor, offset: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """The teacher's parallax ``P`` of one source frame from its K pairs (see the module docstring).

    Args:
        landing: (K, 2, H, W) teacher landing points ``p + F^T(p)`` in target pixels, one per pair.
        rays: (K, 3, H, W) the pairs' ``q`` (:func:`v2g.flow.pair_rays`).
        offset: (K, 3, 1, 1) the pairs' ``b``.
        weight: (K, 1, H, W) the teacher's weight of each pair (0 = invalid), e.g. ``M^T C^gamma``.

    Returns:
        (1, 1, H, W) signed parallax in target pixels: positive for a point in front of the source camera, about 0
        at infinity, negative where the teacher's flows point past infinity; 0 where no pair has weight or no pair
        has a baseline (pure rotation: the flow says nothing of depth). Computed in the landing's dtype, float32 at
        least (pixel coordinates of a 720 px frame keep 1e-4 px in float32, far below any useful tolerance).
    """
    dtype = landing.dtype if landing.dtype == torch.float64 else torch.float32
    u, q, b = landing.to(dtype), rays.to(dtype), offset.to(dtype)
    qz = q[:, 2:3]
    w = torch.where(qz > 0, weight.to(dtype), torch.zeros_like(qz))  # infinity behind the target: no equation
    qz = torch.where(qz > 0, qz, torch.ones_like(qz))
    c = (q[:, :2] - u * qz) / qz
    a = (b[:, :2] - u * b[:, 2:3]) / qz
    aa = (w * (a * a).sum(1, keepdim=True)).sum(0, keepdim=True)
    ac = (w * (a * c).sum(1, keepdim=True)).sum(0, keepdim=True)
    mass = w.sum(0, keepdim=True)
    informative = (aa > torch.finfo(dtype).tiny) & (mass > 0)
    s_hat = -ac / torch.where(informative, aa, torch.ones_like(aa))
    spread = (aa / torch.where(informative, mass, torch.ones_like(mass))).sqrt()
    return torch.where(informative, s_hat * spread, torch.zeros_like(aa))


def far_mask(
    landing: torch.Tensor,
    rays: torch.Tensor,
    offset: torch.Tensor,
    weight: torch.Tensor,
    *,
    tolerance: float,
    radius: int = 0,
) -> torch.Tensor:
    """(1, 1, H, W) bool: the pixels of one source frame the teacher puts at infinity.

    A pixel is far where :func:`teacher_parallax` (same arguments) is below ``tolerance`` pixels and some pair has
    weight there; the mask is then dilated by ``radius`` pixels (the teacher's flow is smoothed across the
    boundary of a sky, so its pixels next to the sky look finite). Pixels without weight neither count nor spread.
    """
    parallax = teacher_parallax(landing, rays, offset, weight)
    core = (parallax < tolerance) & (weight.sum(0, keepdim=True) > 0)
    return dilate(core, radius) if radius > 0 else core
