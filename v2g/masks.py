"""Teacher reliability: the validity mask M^T and confidence C^T of the paper's appendix B.

Convention:
    Flows are (B, 2, H, W) in pixels, forward: ``p_dst = p_src + flow(p_src)``; pixel centres at j + 0.5.
"""

from __future__ import annotations

import math

import torch

from v2g._checks import check_float, check_pair
from v2g.errors import ConfigError
from v2g.flow import pixel_grid, sample_at

__all__ = ["forward_backward_cycle_error", "teacher_reliability"]


def forward_backward_cycle_error(
    flow_fw: torch.Tensor, flow_bw: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cycle error of a flow pair and whether each forward warp lands inside the image.

    ``e(p) = | F_fw(p) + F_bw(p + F_fw(p)) |`` with ``F_bw`` sampled bilinearly at the continuous target p', with
    border padding: a p' inside the image but within half a pixel of its edge reads the edge pixel's backward flow,
    not a blend with zero (which would reject consistent pixels along the border).

    Args:
        flow_fw: (B, 2, H, W) flow from image a to image b.
        flow_bw: (B, 2, H, W) flow from image b to image a.

    Returns:
        error: (B, 1, H, W) cycle error in pixels (0 where the warp leaves the image).
        inside: (B, 1, H, W) bool, target ``p'`` inside ``[0, W) x [0, H)``.
    """
    _, _, height, width = flow_fw.shape
    target = pixel_grid(height, width, device=flow_fw.device, dtype=flow_fw.dtype) + flow_fw
    inside = (target[:, :1] >= 0) & (target[:, :1] < width) & (target[:, 1:] >= 0) & (target[:, 1:] < height)
    back = sample_at(flow_bw, target, padding="border")
    cycle = flow_fw + back
    error = torch.hypot(cycle[:, :1], cycle[:, 1:])  # vector_norm over dim 1 is ~50x slower on CPU
    return torch.where(inside, error, torch.zeros_like(error)), inside


def teacher_reliability(
    flow_fw: torch.Tensor,
    flow_bw: torch.Tensor,
    *,
    max_flow: float = 96.0,
    cycle_ratio: float = 0.08,
    min_confidence: float = 0.4,
    cycle_sigma_ratio: float | None = 0.02,
    magnitude_sigma: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validity M^T and confidence C^T of a teacher flow, exactly as the paper's appendix B.

    A pixel is invalid when its warp leaves the image, ``|F_fw| > max_flow`` pixels, the forward-backward cycle error
    exceeds ``cycle_ratio * min(H, W)``, any flow value involved is non-finite, or its confidence is below
    ``min_confidence``. The confidence combines cycle error e and magnitude m (the paper names both, but no formula):

        ``C = exp(-e / (cycle_sigma_ratio * min(H, W))) * exp(-|F_fw| / magnitude_sigma)``

    with ``magnitude_sigma = 2 * max_flow`` by default. Both scales are relative to the image (the cycle term) or to
    the flow limit (the magnitude term), so they keep their meaning at any resolution: a consistent pixel with
    ``e = 0`` at the 96 px limit keeps C = exp(-0.5) = 0.61; at zero magnitude the 0.4 minimum bites at
    ``e = 0.018 min(H, W)`` (8.8 px at 480 x 720), well inside the hard 0.08 min(H, W) cycle limit.

    Args:
        flow_fw: (B, 2, H, W) teacher flow a -> b in pixels.
        flow_bw: (B, 2, H, W) teacher flow b -> a in pixels.
        max_flow: magnitude limit in pixels of this resolution (the regularizer passes 96 px rescaled from its
            reference resolution).
        cycle_ratio: cycle-error limit as a fraction of min(H, W).
        min_confidence: confidences below this are invalid.
        cycle_sigma_ratio: scale of the cycle term as a fraction of min(H, W); ``None`` calibrates it to the cycle
            limit, ``cycle_ratio / ln(1 / min_confidence)``: a pixel at zero magnitude then reaches the minimum
            confidence exactly at the cycle limit, so the limit is the one that bites.
        magnitude_sigma: scale of the magnitude term in pixels (default ``2 * max_flow``).

    Returns:
        valid: (B, 1, H, W) bool M^T.
        confidence: (B, 1, H, W) float C^T in [0, 1], zero where invalid. Both are detached.
    """
    fn = "teacher_reliability"
    flow_fw, flow_bw = check_pair(fn, flow_fw, flow_bw, names=("flow_fw", "flow_bw"), channels=2)
    check_float(fn, "flow_fw", flow_fw)
    if cycle_sigma_ratio is None:
        cycle_sigma_ratio = (
            cycle_ratio / math.log(1.0 / min_confidence) if 0 < min_confidence < 1 else cycle_ratio
        )
    if max_flow <= 0 or cycle_ratio <= 0 or cycle_sigma_ratio <= 0 or not 0 <= min_confidence <= 1:
        raise ConfigError(
            f"{fn}: expected max_flow > 0, cycle_ratio > 0, cycle_sigma_ratio > 0 and min_confidence "
            f"in [0, 1], got {max_flow}, {cycle_ratio}, {cycle_sigma_ratio}, {min_confidence}."
        )
    sigma_m = 2.0 * max_flow if magnitude_sigma is None else float(magnitude_sigma)
    with torch.no_grad():
        fw, bw = flow_fw.detach().float(), flow_bw.detach().float()
        # the channel sum is finite iff both components are: one isfinite pass on half the data
        finite_fw = torch.isfinite(fw[:, :1] + fw[:, 1:])
        fw = torch.where(finite_fw, fw, torch.zeros_like(fw))
        finite_bw = torch.isfinite(bw[:, :1] + bw[:, 1:])
        bw = torch.where(
            finite_bw, bw, torch.full_like(bw, 1e6)
        )  # a non-finite back flow fails the cycle test
        height, width = fw.shape[-2:]
        short = float(min(height, width))
        error, inside = forward_backward_cycle_error(fw, bw)
        magnitude = torch.hypot(fw[:, :1], fw[:, 1:])
        confidence = torch.exp(-error / (cycle_sigma_ratio * short)) * torch.exp(-magnitude / sigma_m)
        valid = (
            finite_fw
            & inside
            & (magnitude <= max_flow)
            & (error <= cycle_ratio * short)
            & (confidence >= min_confidence)
        )  # error is finite: both inputs were made finite
        confidence = torch.where(valid, confidence, torch.zeros_like(confidence))
    return valid, confidence
