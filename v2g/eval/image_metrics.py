"""Rendering metrics: PSNR, SSIM (kornia) and LPIPS (from local weights only, else reported unavailable).

Convention:
    images ``(B, 3, H, W)`` float in [0, 1] (``max_val = 1``). Every metric is computed per image and then
    averaged over images (the usual 3DGS reporting), not on the concatenated batch.
"""

from __future__ import annotations

from typing import Literal

import kornia
import torch

from v2g._checks import check_pair
from v2g.errors import ShapeError
from v2g.eval.lpips import LPIPS

__all__ = ["SSIM_WINDOW", "psnr", "rendering_metrics", "ssim"]

#: The standard SSIM window (Wang et al. 2004): 11 x 11 Gaussian, sigma 1.5 (kornia's kernel).
SSIM_WINDOW = 11


def psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """PSNR per image, ``10 log10(1 / MSE)`` over the 3 channels and all pixels (``kornia.metrics.psnr``).

    Args:
        pred: ``(B, 3, H, W)`` in [0, 1].
        target: ``(B, 3, H, W)`` in [0, 1].

    Returns:
        ``(B,)`` float64 PSNR in dB (``+inf`` for an identical image).

    Raises:
        ShapeError: shapes differ or are not ``(B, 3, H, W)``.
    """
    check_pair("psnr", pred, target)
    p, t = pred.detach().to(torch.float64), target.detach().to(torch.float64)
    return torch.stack([kornia.metrics.psnr(p[i], t[i], max_val=1.0) for i in range(p.shape[0])])


def ssim(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    window_size: int = SSIM_WINDOW,
    padding: Literal["valid", "same"] = "valid",
) -> torch.Tensor:
    """Mean SSIM per image (``kornia.metrics.ssim``: Gaussian window, sigma 1.5, C1 = 0.01^2, C2 = 0.03^2).

    Args:
        pred: ``(B, 3, H, W)`` in [0, 1].
        target: ``(B, 3, H, W)`` in [0, 1].
        window_size: Gaussian window side (11 = the standard).
        padding: ``"valid"`` averages the SSIM map only where the window fits in the image (Wang et al.;
            equals scikit-image's ``structural_similarity`` with ``gaussian_weights=True``, ``sigma=1.5``,
            ``use_sample_covariance=False``, ``data_range=1``). ``"same"`` averages over every pixel with
            kornia's reflect padding (close to, not equal to, the zero-padded SSIM of the graphdeco 3DGS
            scripts).

    Returns:
        ``(B,)`` float64 mean SSIM over channels and pixels (the map is computed in float32 unless the inputs
        are float64).

    Raises:
        ShapeError: shapes differ, are not ``(B, 3, H, W)``, or the image is smaller than the window.
    """
    check_pair("ssim", pred, target)
    if min(pred.shape[-2:]) < window_size:
        raise ShapeError(
            f"SSIM needs images of at least {window_size}x{window_size} px, got {tuple(pred.shape[-2:])}",
            expected=window_size,
            actual=tuple(pred.shape[-2:]),
        )
    # float32 unless the caller passed float64: 4x faster at 720 px, and SSIM differs by ~1e-7.
    dt = torch.float64 if pred.dtype == torch.float64 else torch.float32
    p, t = pred.detach().to(dt), target.detach().to(dt)
    ssim_map = kornia.metrics.ssim(p, t, window_size, max_val=1.0, padding=padding)
    return ssim_map.to(torch.float64).mean(dim=(1, 2, 3))


def rendering_metrics(
    pred: torch.Tensor,
    target: torch.Tensor,
    *,
    lpips_model: LPIPS | None = None,
    lpips_unavailable_reason: str | None = None,
) -> dict[str, float | str | None]:
    """PSNR, SSIM and (when a model is given) LPIPS, each averaged over the images.

    LPIPS is never estimated or faked: without ``lpips_model`` the result holds ``"lpips": None`` and
    ``"lpips_unavailable"`` with the reason (a caller's reason, e.g. the message of the
    :class:`~v2g.errors.MissingWeightsError` raised by :func:`~v2g.eval.load_lpips`, or a default one).

    Args:
        pred: ``(B, 3, H, W)`` renders in [0, 1].
        target: ``(B, 3, H, W)`` ground-truth images in [0, 1].
        lpips_model: a model from :func:`~v2g.eval.load_lpips`, or ``None``.
        lpips_unavailable_reason: why there is no model (stored when ``lpips_model`` is ``None``).

    Returns:
        ``{"psnr": dB, "ssim": value, "lpips": value or None, "lpips_unavailable": None or reason,
        "num_images": B}``. The mean PSNR is ``+inf`` if any image is identical to its target.

    Raises:
        ShapeError: shapes differ or are not ``(B, 3, H, W)``.
    """
    check_pair("rendering_metrics", pred, target)
    out: dict[str, float | str | None] = {
        "psnr": psnr(pred, target).mean().item(),
        "ssim": ssim(pred, target).mean().item(),
        "lpips": None,
        "lpips_unavailable": None,
        "num_images": pred.shape[0],
    }
    if lpips_model is None:
        out["lpips_unavailable"] = lpips_unavailable_reason or (
            "no LPIPS weights given (v2g never downloads them): pass local backbone and linear-head files"
        )
    else:
        dev = next(lpips_model.parameters()).device
        with torch.no_grad():
            out["lpips"] = lpips_model(pred.to(dev), target.to(dev)).mean().item()
    return out
