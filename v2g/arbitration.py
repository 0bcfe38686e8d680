"""Photometric arbitration: does the teacher's flow explain the restored video better than the current geometry?

Both flows warp the restored target frame back to the source frame; the one with the lower photometric residual
explains the restored video better. The teacher is trusted at a pixel only where it wins by a margin. Agreement
with the current geometry never counts as trust: where both flows are equally good the weight is zero, because
supervising there would only confirm what the Gaussians already believe.

Convention:
    Images are (B, 3, H, W) in [0, 1]; flows (B, 2, H, W) in pixels, forward: ``p_dst = p_src + flow(p_src)``, pixel
    centres at j + 0.5 (:func:`v2g.pixel_grid`).
"""

from __future__ import annotations

import math

import torch

from v2g._filters import box_sum
from v2g.errors import ConfigError, ShapeError
from v2g.flow import sample_at

__all__ = ["arbitration_weight", "check_relative_margin", "photometric_residual"]


def photometric_residual(
    source: torch.Tensor, target: torch.Tensor, landing: torch.Tensor, *, window: int = 3
) -> tuple[torch.Tensor, torch.Tensor]:
    """Residual of explaining ``source`` by ``target`` warped with a correspondence field.

    ``r(p) = box_window( mean_c | source_c(p) - target_c(landing(p)) | )``: the target is sampled bilinearly at the
    landing points, the absolute colour difference averaged over channels and then over a ``window`` x ``window``
    box of source pixels (only pixels whose landing point is inside the target count; a single pixel's residual is
    too noisy to tell two flows apart). Within half a pixel of the target's border the sample is the border value.

    Args:
        source: (B, C, H, W) source frame.
        target: (B, C, H', W') target frame.
        landing: (B, 2, H, W) landing points ``p + flow(p)`` in target pixels (continuous, pixel centres j + 0.5).
        window: odd box size in pixels (1: no pooling).

    Returns:
        residual: (B, 1, H, W) in the images' units (0 where no pixel of the box lands inside).
        inside: (B, 1, H, W) bool, the landing point lies inside ``[0, W') x [0, H')``.
    """
    if source.dim() != 4 or target.dim() != 4 or landing.dim() != 4 or landing.shape[1] != 2:
        raise ShapeError(
            f"photometric_residual: expected source (B,C,H,W), target (B,C,H',W') and landing "
            f"(B,2,H,W), got {tuple(source.shape)}, {tuple(target.shape)}, {tuple(landing.shape)}."
        )
    if landing.shape[-2:] != source.shape[-2:] or source.shape[:2] != target.shape[:2]:
        raise ShapeError(
            f"photometric_residual: source {tuple(source.shape)}, target {tuple(target.shape)} and "
            f"landing {tuple(landing.shape)} do not match."
        )
    if window < 1 or window % 2 == 0:
        raise ConfigError(f"photometric_residual: expected an odd window >= 1, got {window}.", actual=window)
    height, width = target.shape[-2:]
    inside = (
        (landing[:, :1] >= 0) & (landing[:, :1] < width) & (landing[:, 1:] >= 0) & (landing[:, 1:] < height)
    )
    # read as with border padding: a landing point within half a pixel of the edge must not mix in zeros
    clamped = torch.stack([landing[:, 0].clamp(0.5, width - 0.5), landing[:, 1].clamp(0.5, height - 0.5)], 1)
    warped = sample_at(target, clamped)
    diff = (source - warped).abs().mean(dim=1, keepdim=True)
    ok = inside.to(diff.dtype)
    diff = diff * ok
    if window == 1:
        return diff, inside
    total = box_sum(diff, window)
    count = box_sum(ok, window)
    return torch.where(count > 0, total / count.clamp_min(1e-12), torch.zeros_like(total)), inside


def check_relative_margin(value: object, name: str = "relative_margin") -> None:
    """Raise :class:`ConfigError` unless ``value`` is None or a finite number in (0, 0.5) (at 0.5 full trust would
    need a teacher residual of zero); ``name`` is the argument or field the message names."""
    if value is not None and not (
        isinstance(value, (int, float)) and math.isfinite(value) and 0 < value < 0.5
    ):
        raise ConfigError(
            f"{name}: expected a fraction of the geometry's residual in (0, 0.5) or None, got {value!r} (at 0.5 "
            "full trust would need a teacher residual of zero).",
            expected="(0, 0.5)",
            actual=value,
        )


def arbitration_weight(
    residual_teacher: torch.Tensor,
    residual_geometry: torch.Tensor,
    *,
    margin: float,
    relative_margin: float | None = None,
) -> torch.Tensor:
    """Trust in the teacher from the two residuals: ``clamp((r_G - r_T - margin) / margin, 0, 1)``.

    Zero unless the teacher's residual is lower than the geometry's by more than ``margin``; full trust once it is
    lower by ``2 margin``; linear in between (so the weight does not flip between steps on noise). Equal residuals
    (the flows agree, or neither explains the frame) give zero.

    With ``relative_margin`` k the teacher must also win by the fraction k of the geometry's residual: the weight is
    multiplied by ``clamp((r_G - r_T - k r_G) / (k r_G), 0, 1)`` (zero at ``r_T = (1 - k) r_G``, full at
    ``(1 - 2 k) r_G``). A residual's scale follows the local contrast and noise of the frames, so an absolute
    margin alone is strict on faint texture and lax on strong texture; the relative one reads the same everywhere.

    Args:
        residual_teacher: (B, 1, H, W) residual with the teacher's flow (:func:`photometric_residual`).
        residual_geometry: (B, 1, H, W) residual with the current geometry's flow.
        margin: in the residual's units (> 0).
        relative_margin: fraction of the geometry's residual, in (0, 0.5) (None: absolute margin only).

    Returns:
        (B, 1, H, W) weight in [0, 1] (differentiable in both residuals; the regularizer detaches it).
    """
    if not margin > 0:
        raise ConfigError(f"arbitration_weight: expected margin > 0, got {margin}.", actual=margin)
    check_relative_margin(relative_margin, "arbitration_weight: relative_margin")
    if residual_teacher.shape != residual_geometry.shape:
        raise ShapeError(
            f"arbitration_weight: residuals {tuple(residual_teacher.shape)} and "
            f"{tuple(residual_geometry.shape)} differ."
        )
    lead = residual_geometry - residual_teacher
    weight = ((lead - margin) / margin).clamp(0.0, 1.0)
    if relative_margin is not None:
        scale = relative_margin * residual_geometry
        # at r_G = 0 the lead is <= 0, so the ramp is 0 there (no trust) without a special case
        weight = weight * ((lead - scale) / scale.clamp_min(1e-12)).clamp(0.0, 1.0)
    return weight
