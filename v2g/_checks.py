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


def _layout_hint(x: torch.Tensor, channels: int, batch: str, subject: str = "It") -> str:
    """The fix for the common layout mistakes of a map meant to be (batch, channels, H, W), or ``""``; ``subject``
    names the map in the sentence (``"It"``: the message named it already) and in the code of the fix."""
    var = "x" if subject == "It" else subject
    if x.ndim == 4 and x.shape[-1] == channels:
        return f" {subject} looks channels-last ({batch}, H, W, {channels}): pass {var}.permute(0, 3, 1, 2)."
    if x.ndim == 3 and channels == 1:
        return f" {subject} has no channel axis: pass {var}.unsqueeze(1)."
    if x.ndim == 3 and x.shape[0] == channels:
        return f" {subject} has no batch axis: pass {var}.unsqueeze(0)."
    return ""


def check_map(
    func: str, name: str, x: object, channels: int, *, hint: str = "", batch: str = "B"
) -> torch.Tensor:
    """Checks a channels-first map of shape (batch, channels, H, W) and returns it.

    Recognises the common channels-last mistake ``(B, H, W, channels)`` and a missing channel axis ``(B, H, W)`` and
    names the fix in the message.

    Args:
        func: the public function, first word of the message.
        name: the caller's argument name.
        x: the value to check.
        channels: the expected channel count.
        hint: appended to the message when no layout fix is recognised.
        batch: how the message names the batch axis (``"B"``; ``"V"`` views, ``"T"`` frames).

    Raises:
        ShapeError: ``x`` is not a tensor of that shape.
    """
    x = check_tensor(func, name, x)
    if x.ndim == 4 and x.shape[1] == channels:
        return x
    fix = _layout_hint(x, channels, batch) or hint
    raise ShapeError(
        f"{func}: expected {name} of shape ({batch}, {channels}, H, W), got {tuple(x.shape)}.{fix}",
        expected=f"({batch}, {channels}, H, W)",
        actual=tuple(x.shape),
    )


def check_pair(
    func: str,
    a: object,
    b: object,
    *,
    names: tuple[str, str] = ("pred", "target"),
    channels: int = 3,
    batch: str = "B",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Checks two maps of one shape (batch, channels, H, W), e.g. a render and its target image, and returns them.

    Args:
        func: the public function, first word of the message.
        a: the first map; b: the second.
        names: the caller's names of ``a`` and ``b``.
        channels: the expected channel count (3: RGB images).
        batch: how the message names the batch axis.

    Raises:
        ShapeError: either is not a tensor of that shape, or they differ in shape (the message shows both shapes
            and the fix for a channels-last or unbatched one).
    """
    a = check_tensor(func, names[0], a)
    b = check_tensor(func, names[1], b)
    if a.ndim == 4 and a.shape[1] == channels and a.shape == b.shape:
        return a, b
    fix = _layout_hint(a, channels, batch, names[0]) or _layout_hint(b, channels, batch, names[1])
    raise ShapeError(
        f"{func}: expected {names[0]} and {names[1]} of the same shape ({batch}, {channels}, H, W), got "
        f"{tuple(a.shape)} and {tuple(b.shape)}.{fix}",
        expected=f"({batch}, {channels}, H, W) twice",
        actual=(tuple(a.shape), tuple(b.shape)),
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


def split_depth_result(
    func: str, name: str, result: object, *, allow_none: bool = True
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The ``(depth, alpha)`` of what a ``render_depth(cameras, requires_grad)`` callable returned.

    Such a callable may return the depth (B, 1, H, W), a ``(depth, alpha)`` pair (alpha (B, 1, H, W) opacity), a
    ``(depth,)`` one-tuple, or a list of the same; the elements themselves are checked by whoever uses them.

    Args:
        func: the public function, first word of the message.
        name: the caller's name of the callable (``"render_depth"``).
        result: what it returned.
        allow_none: a None depth (returned alone, or first in the tuple) gives ``(None, alpha)`` (no depth for these
            cameras); False: it is an error.

    Returns:
        ``(depth, alpha)``, alpha None when the callable gave none.

    Raises:
        ShapeError: ``result`` is none of these forms, or holds no depth while ``allow_none`` is False.
    """
    if isinstance(result, (tuple, list)) and 1 <= len(result) <= 2:
        depth, alpha = result[0], (result[1] if len(result) == 2 else None)
    elif result is None or isinstance(result, torch.Tensor):
        depth, alpha = result, None
    else:
        got = type(result).__name__ + (
            f" of length {len(result)}" if isinstance(result, (tuple, list)) else ""
        )
        raise ShapeError(
            f"{func}: {name} must return depth or (depth, alpha), got {got}.",
            expected="depth or (depth, alpha)",
            actual=got,
        )
    if depth is None and not allow_none:
        raise ShapeError(
            f"{func}: {name} must return depth or (depth, alpha), got no depth (None).",
            expected="depth or (depth, alpha)",
            actual=None,
        )
    return depth, alpha
