"""The regularizer's fast path: student flow, M^G and the weighted Smooth-L1 in one pass with an analytic gradient.

It computes exactly ``v2g_loss(s * F^S, s * F^T, M^T M^G C^gamma)`` with ``F^S`` from ``geometry_induced_flow`` (the
public reference functions, against which the tests compare values and gradients), but in about a third of the
elementwise passes: the gradient with respect to depth is formed during the forward pass, so backward is one multiply.
Both paths share one nearest-pixel rule (:func:`v2g.flow.nearest_index`, int64) and one occlusion rule
(:func:`v2g.flow.occluded_in_target`: NaN, ``+inf`` and ``<= 0`` target depth occlude nothing).

Derivation: with ``p = d q + b`` (``q = M [u, v, 1]``, ``M = K_j R K_i^-1``, ``b = K_j t``) and ``u' = p_x / p_z``,
``du'/dd = (q_x - u' q_z) / p_z`` and likewise for v'. With ``g = dN/d(u', v') = s W clamp(diff / beta, -1, 1) / 2``
for the numerator ``N = sum(W rho)``: ``dN/dd = (g_x q_x + g_y q_y - (g_x u' + g_y v') q_z) / p_z``. The loss is
``N / clamp(sum W, eps)``; ``sum W`` carries no gradient (the masks are not differentiable), so pooling several pairs
or groups is a sum of numerators over a sum of weights.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from v2g.flow import nearest_index, occluded_in_target

__all__ = ["fused_v2g_loss", "fused_v2g_terms"]


class _FusedV2GTerms(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any,
        depth: torch.Tensor,
        rays: torch.Tensor,
        offset: torch.Tensor,
        target: torch.Tensor,
        teacher_weight: torch.Tensor,
        depth_dst: torch.Tensor | None,
        scale: float,
        beta: float,
        rtol: float,
        min_depth: float,
        dst_size: tuple[int, int],
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        height_dst, width_dst = dst_size
        finite = torch.isfinite(depth)
        nonfinite = finite.numel() - finite.sum()
        ok = finite & (depth > 0)
        d = torch.where(ok, depth, 1.0)  # safe values keep everything finite; W = 0 there
        proj = torch.addcmul(offset, d, rays)
        z = proj[:, 2:3]
        ok &= z > min_depth
        inv_z = torch.where(ok, z.reciprocal(), 0.0)
        uv = proj[:, :2] * inv_z
        ok &= (uv[:, :1] >= 0) & (uv[:, :1] < width_dst) & (uv[:, 1:] >= 0) & (uv[:, 1:] < height_dst)
        if depth_dst is not None:
            index = nearest_index(uv, height_dst, width_dst).view(-1)
            seen = depth_dst.reshape(-1).index_select(0, index).view_as(z)
            ok.masked_fill_(occluded_in_target(z, seen, rtol), False)
        weight = torch.where(ok, teacher_weight, 0.0)
        total = weight.sum()
        diff = (uv - target).mul_(scale)
        rho = F.smooth_l1_loss(diff, diff.new_zeros(()).expand_as(diff), beta=beta, reduction="none")
        numerator = (rho * weight).sum() * 0.5
        g = diff.div_(beta).clamp_(-1.0, 1.0).mul_(weight * (0.5 * scale))
        radial = (g * uv).sum(1, keepdim=True)
        grad_depth = ((g * rays[:, :2]).sum(1, keepdim=True) - radial * rays[:, 2:3]) * inv_z
        ctx.save_for_backward(grad_depth)
        count = (weight > 0).sum()
        ctx.mark_non_differentiable(total, count, nonfinite)
        return numerator, total, count, nonfinite

    @staticmethod
    def backward(ctx: Any, grad_numerator: torch.Tensor, *_: torch.Tensor) -> tuple[Any, ...]:
        (grad_depth,) = ctx.saved_tensors
        return (grad_depth * grad_numerator,) + (None,) * 10


def fused_v2g_terms(
    depth_src: torch.Tensor,
    rays: torch.Tensor,
    offset: torch.Tensor,
    target: torch.Tensor,
    teacher_weight: torch.Tensor,
    dst_size: tuple[int, int],
    depth_dst: torch.Tensor | None,
    *,
    scale: float,
    beta: float,
    occlusion_rtol: float,
    min_depth: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pooled pieces of the V2G loss of B pairs of one size: ``N = sum(W rho)`` and ``sum W``.

    All tensors share one floating dtype (float32 or float64) and device; the caller disables autocast.

    Args:
        depth_src: (B, 1, H, W) differentiable source z-depth (non-finite / non-positive = invalid).
        rays: (B, 3, H, W) ``M [u, v, 1]`` per source pixel centre (see module docstring).
        offset: (B, 3, 1, 1) ``K_dst t`` of the relative pose.
        target: (B, 2, H, W) the teacher's landing point ``p + F^T`` in target pixels.
        teacher_weight: (B, 1, H, W) ``M^T C^gamma``, 0 where the teacher is invalid (and where alpha is too low).
        dst_size: (H', W') of the target images.
        depth_dst: (B, 1, H', W') detached target depth for the occlusion test, or None.
        scale: pixels -> reference pixels; beta: of the Smooth-L1; occlusion_rtol: M^G's relative tolerance;
            min_depth: points at or below this target-camera depth are behind it.

    Returns:
        numerator: scalar ``sum(W rho)``; its gradient reaches ``depth_src`` only.
        weight_sum: scalar ``sum W`` (no gradient).
        count: number of pixels with positive weight.
        nonfinite: number of non-finite source depths (masked out).
    """
    return _FusedV2GTerms.apply(
        depth_src,
        rays,
        offset,
        target,
        teacher_weight,
        depth_dst,
        float(scale),
        float(beta),
        float(occlusion_rtol),
        float(min_depth),
        dst_size,
    )


def fused_v2g_loss(
    depth_src: torch.Tensor,
    rays: torch.Tensor,
    offset: torch.Tensor,
    target: torch.Tensor,
    teacher_weight: torch.Tensor,
    dst_size: tuple[int, int],
    depth_dst: torch.Tensor | None,
    *,
    scale: float,
    beta: float,
    eps: float,
    occlusion_rtol: float,
    min_depth: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted V2G loss ``sum(W rho) / clamp(sum W, eps)`` pooled over B pairs, the number of weighted pixels and
    of non-finite source depths (arguments as :func:`fused_v2g_terms`).

    Returns:
        loss: scalar; a differentiable zero when no pixel has positive weight (count 0).
        count: number of pixels with positive weight.
        nonfinite: number of non-finite source depths (masked out).
    """
    numerator, total, count, nonfinite = fused_v2g_terms(
        depth_src,
        rays,
        offset,
        target,
        teacher_weight,
        dst_size,
        depth_dst,
        scale=scale,
        beta=beta,
        occlusion_rtol=occlusion_rtol,
        min_depth=min_depth,
    )
    return numerator / total.clamp_min(eps), count, nonfinite
