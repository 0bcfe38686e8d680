"""Camera batches for the reference pipeline's data, trajectories and restorers.

The core's ``v2g.Cameras`` is the camera type of the whole project. This module is the one place the reference
pipeline's data layer builds or unpacks one, so the rest of the data code does not care whether
``v2g.Cameras`` is importable yet: :func:`make_cameras` returns ``v2g.Cameras`` when the core provides it and
a minimal :class:`PinholeCameras` stand-in (same attribute names) otherwise; :func:`camera_tensors` accepts
either, or a plain ``(K, w2c)`` pair.

Convention:
    - ``K`` (B, 3, 3) in pixels for an image of ``height`` x ``width``; pixel index j has its centre at j +
      0.5.
    - ``w2c`` (B, 4, 4) world-to-camera, OpenCV axes (x right, y down, z forward): ``X_cam = R X_w + t``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from v2g.errors import ShapeError

__all__ = ["PinholeCameras", "camera_tensors", "make_cameras"]


@dataclass
class PinholeCameras:
    """A minimal batch of pinhole cameras with the attribute names of ``v2g.Cameras``.

    Used only where the core's ``v2g.Cameras`` is unavailable. Attributes: ``K`` (B, 3, 3) px, ``w2c`` (B, 4,
    4), ``height``, ``width`` (pixels).
    """

    K: Tensor
    w2c: Tensor
    height: int
    width: int

    def __len__(self) -> int:
        return int(self.K.shape[0])

    def __getitem__(self, idx: Any) -> PinholeCameras:
        K, w2c = self.K[idx], self.w2c[idx]
        if K.ndim == 2:
            K, w2c = K[None], w2c[None]
        return PinholeCameras(K, w2c, self.height, self.width)

    @property
    def c2w(self) -> Tensor:
        """(B, 4, 4) camera-to-world."""
        return torch.linalg.inv(self.w2c)

    def to(self, *args: Any, **kwargs: Any) -> PinholeCameras:
        return PinholeCameras(
            self.K.to(*args, **kwargs), self.w2c.to(*args, **kwargs), self.height, self.width
        )


def make_cameras(K: Tensor, w2c: Tensor, height: int, width: int) -> Any:
    """Build ``v2g.Cameras(K, w2c, height, width)``, or a :class:`PinholeCameras` when the core lacks it.

    Args:
        K: (B, 3, 3) intrinsics in pixels.
        w2c: (B, 4, 4) world-to-camera, OpenCV axes.
        height: image height in pixels.
        width: image width in pixels.

    Raises:
        ShapeError: ``K`` or ``w2c`` has the wrong shape, or their batch sizes differ.
    """
    if K.ndim != 3 or tuple(K.shape[1:]) != (3, 3):
        raise ShapeError(f"make_cameras: expected K of shape (B, 3, 3), got {tuple(K.shape)}.")
    if w2c.ndim != 3 or tuple(w2c.shape[1:]) != (4, 4) or w2c.shape[0] != K.shape[0]:
        raise ShapeError(
            f"make_cameras: expected w2c of shape ({K.shape[0]}, 4, 4) to match K, got {tuple(w2c.shape)}."
        )
    try:
        from v2g import Cameras  # type: ignore[attr-defined]
    except ImportError:
        return PinholeCameras(K, w2c, int(height), int(width))
    return Cameras(K, w2c, int(height), int(width))


def camera_tensors(cameras: Any) -> tuple[Tensor, Tensor]:
    """``(K (B, 3, 3), w2c (B, 4, 4))`` of ``v2g.Cameras``, :class:`PinholeCameras` or a ``(K, w2c)`` pair.

    Raises:
        ShapeError: the object carries neither ``.K``/``.w2c`` nor is a pair of tensors of those shapes.
    """
    if isinstance(cameras, (tuple, list)) and len(cameras) == 2:
        K, w2c = cameras
    elif hasattr(cameras, "K") and hasattr(cameras, "w2c"):
        K, w2c = cameras.K, cameras.w2c
    else:
        raise ShapeError(
            "camera_tensors: expected a v2g.Cameras (with .K and .w2c) or a (K, w2c) pair, "
            f"got {type(cameras).__name__}."
        )
    if not (isinstance(K, Tensor) and isinstance(w2c, Tensor)):
        raise ShapeError(
            f"camera_tensors: expected tensors, got {type(K).__name__} and {type(w2c).__name__}."
        )
    if K.ndim != 3 or tuple(K.shape[1:]) != (3, 3) or w2c.ndim != 3 or tuple(w2c.shape[1:]) != (4, 4):
        raise ShapeError(
            "camera_tensors: expected K (B, 3, 3) and w2c (B, 4, 4), "
            f"got {tuple(K.shape)} and {tuple(w2c.shape)}."
        )
    return K, w2c
