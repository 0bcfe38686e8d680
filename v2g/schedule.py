"""The V2G weight schedule (appendix B): linear warm-up over valid updates and the cap against the base loss.

The functions are pure: the caller (``V2GRegularizer``) owns the counter of valid updates. :func:`scheduled_term` is
the same schedule on device tensors, so that a training step needs no device-to-host read.
"""

from __future__ import annotations

import math

import torch

from v2g.errors import ConfigError

__all__ = ["cap_scale", "scheduled_term", "warmup_weight"]


def warmup_weight(valid_updates: int, *, lambda_v2g: float = 0.014, warmup_updates: int = 100) -> float:
    """``lambda * min(1, n / warmup)`` for the n-th valid update (n counts the current one; n = 0 gives 0).

    An update is valid when its pair has at least one pixel of positive weight. ``warmup_updates = 0`` means no
    warm-up: the full weight from the first valid update on.
    """
    if valid_updates < 0:
        raise ConfigError(f"warmup_weight: expected valid_updates >= 0, got {valid_updates}.")
    if warmup_updates < 0 or lambda_v2g < 0:
        raise ConfigError(
            f"warmup_weight: expected warmup_updates >= 0 and lambda_v2g >= 0, got {warmup_updates} "
            f"and {lambda_v2g}."
        )
    if valid_updates == 0:
        return 0.0
    if warmup_updates == 0:
        return float(lambda_v2g)
    return float(lambda_v2g) * min(1.0, valid_updates / warmup_updates)


def cap_scale(weighted_term: float, base_loss: float | None, *, cap_ratio: float = 0.9) -> float:
    """Factor in (0, 1] that keeps ``scale * weighted_term <= cap_ratio * base_loss``.

    Computed on detached values, so it rescales the term without changing the direction of its gradient. No base
    loss (None) or a non-finite one means no cap; a non-positive base loss caps the term to zero.
    """
    if cap_ratio <= 0:
        raise ConfigError(f"cap_scale: expected cap_ratio > 0, got {cap_ratio}.")
    if base_loss is None or not math.isfinite(base_loss) or not math.isfinite(weighted_term):
        return 1.0
    if weighted_term <= 0:
        return 1.0
    limit = cap_ratio * max(base_loss, 0.0)
    return 1.0 if weighted_term <= limit else limit / weighted_term


def scheduled_term(
    raw: torch.Tensor,
    valid: torch.Tensor,
    tally: torch.Tensor,
    base: torch.Tensor | None,
    *,
    lambda_v2g: float,
    warmup_updates: int,
    cap_ratio: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`warmup_weight` and :func:`cap_scale` on the device, without reading anything back to the host.

    Args:
        raw: scalar raw V2G loss (differentiable).
        valid: scalar bool: whether this update counts (the caller folds in every skip condition).
        tally: (3,) running ``[valid updates, cap binds, sum of shares]`` before this update (any float dtype).
        base: scalar detached base loss, or None (no cap).
        lambda_v2g, warmup_updates, cap_ratio: as :class:`v2g.V2GConfig`.

    Returns:
        loss: ``cap_scale * lambda_n * raw`` where valid, else a differentiable zero.
        weight: lambda_n of this update (0 when no valid update happened yet).
        factor: the cap factor in (0, 1] (1 without a base loss).
        tally: the updated running tally.
    """
    count = tally[0] + valid.to(tally.dtype)
    ramp = count.clamp(max=1.0) if warmup_updates == 0 else (count / warmup_updates).clamp(max=1.0)
    weight = ramp * lambda_v2g
    raw_d = raw.detach().to(tally.dtype)
    term = weight * raw_d
    if base is None:
        factor = torch.ones_like(term)
        share = torch.zeros_like(term)
    else:
        base_d = base.to(tally.dtype)
        limit = cap_ratio * base_d.clamp_min(0.0)
        factor = torch.where(term > limit, limit / term.clamp_min(torch.finfo(term.dtype).tiny), 1.0)
        share = torch.where(base_d > 0, term * factor / base_d.clamp_min(torch.finfo(term.dtype).tiny), 0.0)
    capped = valid & (factor < 1.0)
    step_tally = torch.stack([valid.to(tally.dtype), capped.to(tally.dtype), torch.where(valid, share, 0.0)])
    loss = torch.where(valid, raw * (weight * factor).to(raw.dtype), torch.zeros_like(raw))
    return loss, weight, factor, tally + step_tally
