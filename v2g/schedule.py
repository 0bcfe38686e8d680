"""The V2G weight schedule (appendix B): linear warm-up over valid updates and the cap against the base loss.

Both functions are pure: the caller (``V2GRegularizer``) owns the counter of valid updates.
"""

from __future__ import annotations

import math

from v2g.errors import ConfigError

__all__ = ["cap_scale", "warmup_weight"]


def warmup_weight(valid_updates: int, *, lambda_v2g: float = 0.014, warmup_updates: int = 100) -> float:
    """``lambda * min(1, n / warmup)`` for the n-th valid update (n counts the current one; n = 0 gives 0).

    An update is valid when its pair has at least one pixel of positive weight. ``warmup_updates = 0`` means no
    warm-up: the full weight from the first valid update on.
    """
    if valid_updates < 0:
        raise ConfigError(f"warmup_weight: expected valid_updates >= 0, got {valid_updates}.")
    if warmup_updates < 0 or lambda_v2g < 0:
        raise ConfigError(f"warmup_weight: expected warmup_updates >= 0 and lambda_v2g >= 0, got {warmup_updates} "
                          f"and {lambda_v2g}.")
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
