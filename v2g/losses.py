"""The reliability-weighted V2G loss (paper equation 3, appendix B)."""

from __future__ import annotations

import torch

from v2g._checks import check_map, check_same_device
from v2g.errors import ConfigError, InputError, ShapeError

__all__ = ["reliability_weight", "v2g_loss"]


def reliability_weight(
    teacher_valid: torch.Tensor, geometric_valid: torch.Tensor, confidence: torch.Tensor, gamma: float = 1.5
) -> torch.Tensor:
    """``W = M^T * M^G * C^gamma`` (all (B, 1, H, W)); detached, float, zero where either mask is False."""
    conf = confidence.detach()
    conf = (conf if conf.is_floating_point() else conf.float()).clamp(0.0, 1.0)
    mask = teacher_valid.bool() & geometric_valid.bool()
    return torch.where(mask, conf.pow(gamma), torch.zeros_like(conf))


def v2g_loss(
    student: torch.Tensor, teacher: torch.Tensor, weight: torch.Tensor, beta: float = 1.0, eps: float = 1e-6
) -> torch.Tensor:
    """Reliability-weighted Smooth-L1 between student and teacher flow.

    ``rho = (SmoothL1_beta(du) + SmoothL1_beta(dv)) / 2`` and ``L = sum(W rho) / clamp(sum(W), eps)``, pooled over the
    whole batch. Pixels with zero weight contribute nothing, even if their flows are non-finite; an all-zero weight
    gives a differentiable zero (gradients are zero, never NaN).

    Args:
        student: (B, 2, H, W) geometry-induced flow in pixels (differentiable).
        teacher: (B, 2, H, W) teacher flow in pixels (detached inside).
        weight: (B, 1, H, W) non-negative, finite reliability W (e.g. :func:`reliability_weight`).
        beta: Smooth-L1 transition point in pixels (the paper: 1).
        eps: lower clamp of the normaliser (the paper: 1e-6).

    Returns:
        Scalar loss tensor.

    Raises:
        InputError: negative or non-finite weights (a negative weight would reward disagreement).
    """
    fn = "v2g_loss"
    student = check_map(fn, "student", student, 2)
    teacher = check_map(fn, "teacher", teacher, 2)
    weight = check_map(fn, "weight", weight, 1)
    if (
        teacher.shape != student.shape
        or weight.shape[0] != student.shape[0]
        or weight.shape[-2:] != student.shape[-2:]
    ):
        raise ShapeError(
            f"{fn}: student {tuple(student.shape)}, teacher {tuple(teacher.shape)} and weight "
            f"{tuple(weight.shape)} must share batch and size.",
            actual=(tuple(student.shape), tuple(teacher.shape)),
        )
    check_same_device(fn, student=student, teacher=teacher, weight=weight)
    if beta <= 0 or eps <= 0:
        raise ConfigError(f"{fn}: expected beta > 0 and eps > 0, got beta={beta}, eps={eps}.")
    weight = weight.detach().to(student.dtype)
    low = weight.amin() if weight.numel() else weight.new_zeros(())
    if not bool(torch.isfinite(weight).all()) or bool(low < 0):
        raise InputError(
            f"{fn}: expected weight >= 0 and finite (a reliability), got minimum {float(low):.4g} "
            f"and {int((~torch.isfinite(weight)).sum())} non-finite values; build it with "
            "v2g.reliability_weight or clamp it with weight.clamp_min(0).nan_to_num(0.0).",
            expected=">= 0, finite",
            actual=float(low),
        )
    used = weight > 0
    diff = torch.where(used, student - teacher.detach().to(student.dtype), torch.zeros_like(student))
    absdiff = diff.abs()
    rho = torch.where(absdiff < beta, 0.5 * diff * diff / beta, absdiff - 0.5 * beta).mean(
        dim=1, keepdim=True
    )
    return (weight * rho).sum() / weight.sum().clamp_min(eps)
