"""The regularizer's fast path: student flow, M^G and the weighted Smooth-L1 in one pass with an analytic gradient.

It computes exactly ``v2g_loss(s * F^S, s * F^T, M^T M^G C^gamma)`` with ``F^S`` from ``geometry_induced_flow`` (the
public reference functions, against which the tests compare values and gradients), but in about a third of the
elementwise passes: the gradient with respect to depth is formed during the forward pass, so backward is one multiply.

Derivation: with ``p = d q + b`` (``q = M [u, v, 1]``, ``M = K_j R K_i^-1``, ``b = K_j t``) and ``u' = p_x / p_z``,
``du'/dd = (q_x - u' q_z) / p_z`` and likewise for v'. With ``g = dL/d(u', v') = s W clamp(diff / beta, -1, 1) /
(2 sum W)``: ``dL/dd = (g_x q_x + g_y q_y - (g_x u' + g_y v') q_z) / p_z``.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

__all__ = ["fused_v2g_loss"]


class _FusedV2GLoss(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, depth: torch.Tensor, rays: torch.Tensor, offset: torch.Tensor, target: torch.Tensor,
                teacher_weight: torch.Tensor, depth_dst: torch.Tensor | None, scale: float, beta: float, eps: float,
                rtol: float, min_depth: float, dst_size: tuple[int, int]
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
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
            # nearest target pixel at p', as grid_sample(mode="nearest", align_corners=False)
            col = uv[:, 0].floor().clamp_(0, width_dst - 1)
            row = uv[:, 1].floor().clamp_(0, height_dst - 1)
            index = (row * width_dst + col).long().view(-1)
            seen = depth_dst.reshape(-1).index_select(0, index).view_as(z)
            ok &= (seen <= 0) | (z <= seen * (1.0 + rtol))
        weight = torch.where(ok, teacher_weight, 0.0)
        total = weight.sum()
        norm = total.clamp_min(eps)
        diff = (uv - target).mul_(scale)
        rho = F.smooth_l1_loss(diff, diff.new_zeros(()).expand_as(diff), beta=beta, reduction="none")
        loss = (rho * weight).sum() * (0.5 / norm)
        g = diff.div_(beta).clamp_(-1.0, 1.0).mul_(weight * (0.5 * scale / norm))
        radial = (g * uv).sum(1, keepdim=True)
        grad_depth = ((g * rays[:, :2]).sum(1, keepdim=True) - radial * rays[:, 2:3]) * inv_z
        ctx.save_for_backward(grad_depth)
        count = (weight > 0).sum()
        ctx.mark_non_differentiable(count, nonfinite)
        return loss, count, nonfinite

    @staticmethod
    def backward(ctx: Any, grad_loss: torch.Tensor, *_: torch.Tensor) -> tuple[Any, ...]:
        (grad_depth,) = ctx.saved_tensors
        return (grad_depth * grad_loss,) + (None,) * 11


def fused_v2g_loss(depth_src: torch.Tensor, rays: torch.Tensor, offset: torch.Tensor, target: torch.Tensor,
                   teacher_weight: torch.Tensor, dst_size: tuple[int, int], depth_dst: torch.Tensor | None, *, scale: float, beta: float,
                   eps: float, occlusion_rtol: float, min_depth: float = 1e-6
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted V2G loss of one pair, its number of weighted pixels and of non-finite source depths.

    Args:
        depth_src: (1, 1, H, W) differentiable source z-depth (non-finite / non-positive = invalid).
        rays: (1, 3, H, W) ``M [u, v, 1]`` per source pixel centre (see module docstring).
        offset: (1, 3, 1, 1) ``K_dst t`` of the relative pose.
        target: (1, 2, H, W) the teacher's landing point ``p + F^T`` in target pixels.
        teacher_weight: (1, 1, H, W) ``M^T C^gamma``, 0 where the teacher is invalid (and where alpha is too low).
        dst_size: (H', W') of the target image.
        depth_dst: (1, 1, H', W') detached target depth for the occlusion test, or None. ``<= 0`` and ``+inf``
            occlude nothing; NaN masks the pixels that land on it.
        scale: pixels -> reference pixels; beta, eps: of the Smooth-L1 and the normaliser; occlusion_rtol: M^G's
            relative tolerance; min_depth: points at or below this target-camera depth are behind it.

    Returns:
        loss: scalar; its gradient reaches ``depth_src`` only.
        count: number of pixels with positive weight (0: no valid pixel; the loss is then a differentiable zero).
        nonfinite: number of non-finite source depths (masked out).
    """
    return _FusedV2GLoss.apply(depth_src, rays, offset, target, teacher_weight, depth_dst, float(scale), float(beta),
                               float(eps), float(occlusion_rtol), float(min_depth), dst_size)
