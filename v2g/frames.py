"""Validation of restored frames, the one check every restorer, oracle and ``V2GRegularizer.add_clip`` shares.

A restorer's output is trusted data for the teacher: frames in 0..255, NaN frames or a constant frame would otherwise
get full teacher confidence. :func:`check_restored_frames` refuses them with a message that names the producer
(``source``), the frame index and the fix.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from v2g.errors import InputError, ShapeError

if TYPE_CHECKING:
    from v2g.cameras import Cameras

__all__ = ["FRAME_RANGE_TOL", "MIN_FRAME_STD", "check_restored_frames"]

FRAME_RANGE_TOL = 1e-3
"""Slack around [0, 1] that restored frames may have (resampling and codec overshoot)."""

MIN_FRAME_STD = 1e-6
"""A frame whose pixel standard deviation is below this is constant: it carries no flow."""


def check_restored_frames(
    frames: object,
    *,
    source: str,
    cameras: Cameras | None = None,
    depth: torch.Tensor | None = None,
    depth_valid: torch.Tensor | None = None,
    min_frames: int = 1,
    tol: float = FRAME_RANGE_TOL,
    min_std: float = MIN_FRAME_STD,
) -> torch.Tensor:
    """Checks a clip of restored frames (and an optional depth) and returns the frames unchanged.

    Args:
        frames: (T, 3, H, W) floating RGB in [0, 1] (within ``tol``), any device.
        source: who produced them, for the message (``"restorer 'oracle'"``, ``"V2GRegularizer.add_clip"``).
        cameras: the clip's T cameras; when given, T and (H, W) must match them.
        depth: optional (T, 1, H, W) floating depth delivered with the frames; finite wherever valid.
        depth_valid: optional (T, 1, H, W) bool mask of the valid depth pixels (default: every pixel).
        min_frames: the fewest frames accepted (``add_clip`` needs 2 for one pair).
        tol: slack around [0, 1].
        min_std: per-frame pixel standard deviation below which a frame is refused as constant.

    Returns:
        ``frames``, unchanged.

    Raises:
        ShapeError: not a tensor, integer dtype, wrong shape, fewer than ``min_frames`` frames, or a mismatch with
            ``cameras``.
        InputError: non-finite values, values outside [0, 1] (the message recognises 0..255 and [-1, 1]), a
            constant frame, or non-finite valid depth.

    Example:
        >>> import torch
        >>> from v2g.frames import check_restored_frames
        >>> _ = check_restored_frames(torch.rand(4, 3, 8, 8), source="restorer 'demo'")
    """
    who = f"{source}: restored frames"
    if not isinstance(frames, torch.Tensor):
        raise ShapeError(
            f"{who} must be a torch.Tensor of shape (T, 3, H, W), got {type(frames).__name__}.",
            expected="torch.Tensor",
            actual=type(frames).__name__,
        )
    if not frames.is_floating_point():
        fix = (
            " divide by 255: frames.float() / 255"
            if frames.dtype == torch.uint8
            else " convert with .float()"
        )
        raise ShapeError(
            f"{who} have dtype {frames.dtype}; expected floating RGB in [0, 1]:{fix}.",
            expected="floating dtype in [0, 1]",
            actual=str(frames.dtype),
        )
    if frames.ndim != 4 or frames.shape[1] != 3:
        hint = ""
        if frames.ndim == 4 and frames.shape[-1] == 3:
            hint = " They look channels-last (T, H, W, 3): pass frames.permute(0, 3, 1, 2)."
        elif frames.ndim == 3 and frames.shape[0] == 3:
            hint = " A single frame needs a time axis: frames.unsqueeze(0)."
        raise ShapeError(
            f"{who} must have shape (T, 3, H, W), got {tuple(frames.shape)}.{hint}",
            expected="(T, 3, H, W)",
            actual=tuple(frames.shape),
        )
    count, _, height, width = frames.shape
    if count < min_frames:
        raise ShapeError(
            f"{who}: got {count} frame(s), need at least {min_frames} (a V2G pair needs two frames of "
            "one clip); restore a longer clip or drop it.",
            expected=f">= {min_frames}",
            actual=count,
        )
    if cameras is not None:
        if len(cameras) != count:
            raise ShapeError(
                f"{who}: {count} frames but {len(cameras)} cameras; give one camera per frame.",
                expected=count,
                actual=len(cameras),
            )
        if (cameras.height, cameras.width) != (height, width):
            raise ShapeError(
                f"{who} are {height}x{width} but the cameras are for {cameras.height}x{cameras.width}; "
                f"use cameras.resize({height}, {width}) or resize the frames.",
                expected=(height, width),
                actual=(cameras.height, cameras.width),
            )
    if count and height * width:
        _check_values(who, frames.detach().reshape(count, -1), tol, min_std)
    if depth is not None:
        _check_depth(source, depth, depth_valid, (count, height, width))
    return frames


def _first(mask: torch.Tensor) -> int:
    """Index of the first True entry of a 1-D bool tensor (the caller knows one exists)."""
    return int(mask.nonzero()[0, 0])


def _check_values(who: str, flat: torch.Tensor, tol: float, min_std: float) -> None:
    """Per-frame finiteness, range and spread of ``flat`` (T, N); one host sync when the clip is good."""
    finite = torch.isfinite(flat).all(dim=1)
    stats = flat.float()
    lo, hi = stats.amin(dim=1), stats.amax(dim=1)
    std = stats.std(dim=1) if stats.shape[1] > 1 else torch.zeros_like(lo)
    bad_range = (lo < -tol) | (hi > 1.0 + tol)
    constant = std < min_std
    if bool((~finite | bad_range | constant).any()):  # the one sync when the frames are good
        if not bool(finite.all()):
            t = _first(~finite)
            raise InputError(
                f"{who}: frame {t} contains NaN or inf; the restorer failed on this clip (check its "
                "inputs and weights, or drop the clip).",
                expected="finite",
                actual=f"frame {t}",
            )
        t = _first(bad_range) if bool(bad_range.any()) else _first(constant)
        low, high = float(lo[t]), float(hi[t])
        if bool(bad_range.any()):
            if high > 1.0 + tol and high <= 255.0 + tol and low >= -tol:
                fix = "frames look like 0..255: divide by 255"
            elif low >= -1.0 - tol and high <= 1.0 + tol:
                fix = "frames look like [-1, 1]: map them with (frames + 1) / 2"
            else:
                fix = "map them to [0, 1] (undo any mean/std normalisation) or clamp the restorer's output"
            raise InputError(
                f"{who}: frame {t} has values in [{low:.4g}, {high:.4g}], expected [0, 1] within "
                f"{tol:g}; {fix}.",
                expected="[0, 1]",
                actual=(low, high),
            )
        raise InputError(
            f"{who}: frame {t} is constant (pixel std {float(std[t]):.3g} < {min_std:g}); a blank "
            "frame carries no flow: check the restorer's output or drop the clip.",
            expected=f"std >= {min_std:g}",
            actual=float(std[t]),
        )


def _check_depth(
    source: str, depth: torch.Tensor, valid: torch.Tensor | None, size: tuple[int, int, int]
) -> None:
    who = f"{source}: depth delivered with the restored frames"
    count, height, width = size
    if not isinstance(depth, torch.Tensor) or not depth.is_floating_point():
        got = depth.dtype if isinstance(depth, torch.Tensor) else type(depth).__name__
        raise ShapeError(
            f"{who} must be a floating tensor of shape ({count}, 1, {height}, {width}), got {got}; "
            "integer depth (e.g. uint16 millimetres) must be converted to scene units first.",
            expected="floating",
            actual=str(got),
        )
    if tuple(depth.shape) != (count, 1, height, width):
        raise ShapeError(
            f"{who} must have shape ({count}, 1, {height}, {width}) to match the frames, got "
            f"{tuple(depth.shape)}.",
            expected=(count, 1, height, width),
            actual=tuple(depth.shape),
        )
    bad = ~torch.isfinite(depth.detach())
    if valid is not None:
        if not isinstance(valid, torch.Tensor) or tuple(valid.shape) != tuple(depth.shape):
            raise ShapeError(
                f"{source}: depth_valid must be a bool tensor of shape {tuple(depth.shape)}.",
                expected=tuple(depth.shape),
                actual=getattr(valid, "shape", type(valid).__name__),
            )
        bad = bad & valid.to(device=bad.device, dtype=torch.bool)
    per_frame = bad.reshape(count, -1).any(dim=1)
    if bool(per_frame.any()):
        t = _first(per_frame)
        raise InputError(
            f"{who}: frame {t} has NaN or inf depth at valid pixels; mark missing depth with "
            "depth_valid (or 0) instead of NaN, or drop the depth.",
            expected="finite",
            actual=f"frame {t}",
        )
