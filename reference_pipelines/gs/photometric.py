"""The photometric objective of 3DGS and Bi-FlowGS, and the training-view PSNR of the step log.

``L_photo = (1 - l) L1 + l (1 - SSIM)`` with ``l = 0.2`` (paper eq. in section 3.3, 3DGS), SSIM with an 11x11
Gaussian window (sigma 1.5) from kornia. Note that ``kornia.losses.ssim_loss`` returns ``(1 - SSIM) / 2``, so the
paper's ``0.2 (1 - SSIM)`` is ``0.4 * ssim_loss``; this module calls ``kornia.metrics.ssim`` and writes ``1 - SSIM``
explicitly to avoid that trap. The loss's SSIM averages kornia's map over every pixel (reflect padding, as the 3DGS
loss does); the SSIM a run *reports* is :func:`v2g.eval.ssim` (valid padding), the same number ``eval`` and
``bench`` give (:func:`~..evaluate.views.evaluate_views`).
"""

from __future__ import annotations

import torch
from kornia.metrics import ssim as kornia_ssim
from torch import Tensor

from v2g._checks import check_pair

__all__ = ["l1", "photometric_loss", "psnr"]

SSIM_WINDOW = 11


def l1(pred: Tensor, target: Tensor) -> Tensor:
    """Mean absolute error over all pixels and channels (scalar)."""
    check_pair("l1", pred, target)
    return (pred - target).abs().mean()


def photometric_loss(pred: Tensor, target: Tensor, lambda_ssim: float = 0.2) -> Tensor:
    """``(1 - lambda_ssim) * L1 + lambda_ssim * (1 - SSIM)`` of (B, 3, H, W) images (scalar, differentiable)."""
    check_pair("photometric_loss", pred, target)
    loss = (1.0 - lambda_ssim) * (pred - target).abs().mean()
    if lambda_ssim > 0.0:
        loss = loss + lambda_ssim * (1.0 - kornia_ssim(pred, target, SSIM_WINDOW).mean())
    return loss


@torch.no_grad()
def psnr(pred: Tensor, target: Tensor) -> Tensor:
    """PSNR in dB of (B, 3, H, W) images with peak 1, averaged over the batch (per-image PSNR, then the mean);
    ``pred`` is clamped to [0, 1] first, as saved images would be."""
    check_pair("psnr", pred, target)
    mse = ((pred.clamp(0.0, 1.0) - target) ** 2).flatten(1).mean(dim=1).clamp_min(1e-10)
    return (-10.0 * torch.log10(mse)).mean()
