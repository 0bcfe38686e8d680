"""The teacher at the restorer's resolution: flows and frames moved exactly onto the render grid.

A restorer may return frames larger than the trainer's renders (video models give 480 x 720 whatever the trainer's
size). The teacher is computed on those frames and its flow resampled to the render grid under the pixel-centre
convention: render pixel centre ``p = (j + 0.5, i + 0.5)`` is the continuous point ``(s_x p_x, s_y p_y)`` of the
restorer's grid (``s = restorer size / render size`` per axis), the flow is read there bilinearly and divided by
``s`` per component, so that ``p + F(p)`` lands where the fine flow lands, in render pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from v2g.errors import ShapeError
from v2g.flow import pixel_grid, sample_at

__all__ = ["resample_flow", "resize_frames"]


def resample_flow(flow: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(B, 2, H', W') flow in pixels of its own grid -> (B, 2, height, width) flow in pixels of the render grid.

    Exact for any flow that is affine in the image coordinates (bilinear interpolation reproduces it), and the
    identity when the sizes are equal. Non-finite values propagate to the pixels that read them (the reliability
    mask then removes them).
    """
    if flow.dim() != 4 or flow.shape[1] != 2:
        raise ShapeError(f"resample_flow: expected flow (B, 2, H, W), got {tuple(flow.shape)}.")
    fine_h, fine_w = flow.shape[-2:]
    if (fine_h, fine_w) == (height, width):
        return flow
    sx, sy = fine_w / width, fine_h / height
    scale = torch.tensor([sx, sy], dtype=flow.dtype, device=flow.device).view(1, 2, 1, 1)
    at = pixel_grid(height, width, device=flow.device, dtype=flow.dtype) * scale
    # border clamping: a render pixel centre of a non-integer ratio may fall within half a fine pixel of the edge
    at = torch.stack([at[:, 0].clamp(0.5, fine_w - 0.5), at[:, 1].clamp(0.5, fine_h - 0.5)], 1)
    return sample_at(flow, at.expand(flow.shape[0], -1, -1, -1)) / scale


def resize_frames(frames: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(T, C, H', W') frames -> (T, C, height, width): area average for integer down-ratios, else antialiased
    bilinear (pixel-centre aligned), unchanged at equal size."""
    if tuple(frames.shape[-2:]) == (height, width):
        return frames
    fine_h, fine_w = frames.shape[-2:]
    if fine_h % height == 0 and fine_w % width == 0:
        return F.avg_pool2d(frames, (fine_h // height, fine_w // width))
    return F.interpolate(frames, size=(height, width), mode="bilinear", align_corners=False, antialias=True)
