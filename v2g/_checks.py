"""Cheap argument checks shared by the public functions (shape, dtype, device), raising :mod:`v2g.errors`."""

from __future__ import annotations

import torch

from v2g.errors import DeviceError, ShapeError


def check_tensor(func: str, name: str, x: object) -> torch.Tensor:
    """Raises unless ``x`` is a tensor; returns it."""
    if not isinstance(x, torch.Tensor):
        raise ShapeError(
            f"{func}: expected {name} to be a torch.Tensor, got {type(x).__name__}.",
            expected="torch.Tensor",
            actual=type(x).__name__,
        )
    return x


def check_float(func: str, name: str, x: torch.Tensor) -> None:
    """Raises unless ``x`` has a floating dtype."""
    if not x.is_floating_point():
        raise ShapeError(
            f"{func}: expected {name} with a floating dtype, got {x.dtype}; convert with .float().",
            expected="floating dtype",
            actual=str(x.dtype),
        )


def check_map(func: str, name: str, x: object, channels: int, *, hint: str = "") -> torch.Tensor:
    """Checks a channels-first map of shape (B, channels, H, W) and returns it.

    Recognises the common channels-last mistake ``(B, H, W, channels)`` and a missing channel axis ``(B, H, W)`` and
    names the fix in the message.
    """
    x = check_tensor(func, name, x)
    if x.ndim == 4 and x.shape[1] == channels:
        return x
    fix = hint
    if x.ndim == 4 and x.shape[-1] == channels:
        fix = f" It looks channels-last (B, H, W, {channels}): pass x.permute(0, 3, 1, 2)."
    elif x.ndim == 3 and channels == 1:
        fix = " It has no channel axis: pass x.unsqueeze(1)."
    elif x.ndim == 3 and x.shape[0] == channels:
        fix = " It has no batch axis: pass x.unsqueeze(0)."
    raise ShapeError(
        f"{func}: expected {name} of shape (B, {channels}, H, W), got {tuple(x.shape)}.{fix}",
        expected=f"(B, {channels}, H, W)",
        actual=tuple(x.shape),
    )


def check_same_device(func: str, **tensors: torch.Tensor) -> None:
    """Raises :class:`DeviceError` when the named tensors are not on one device."""
    devices = {name: t.device for name, t in tensors.items()}
    if len(set(devices.values())) > 1:
        listing = ", ".join(f"{n} on {d}" for n, d in devices.items())
        raise DeviceError(
            f"{func}: expected all tensors on one device, got {listing}; move them with .to(device).",
            expected="one device",
            actual=devices,
        )


def check_spatial(func: str, name: str, x: torch.Tensor, batch: int, height: int, width: int) -> None:
    """Raises unless ``x`` has batch ``batch`` and spatial size ``(height, width)``."""
    if x.shape[0] != batch or tuple(x.shape[-2:]) != (height, width):
        raise ShapeError(
            f"{func}: expected {name} with batch {batch} and size (H, W) = ({height}, {width}) to match the cameras, "
            f"got shape {tuple(x.shape)}. Resize the cameras with cameras.resize(H, W) to the image resolution.",
            expected=(batch, height, width),
            actual=tuple(x.shape),
        )
