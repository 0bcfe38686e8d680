"""Unpacking camera batches for the reference pipeline's data, trajectories and restorers.

The camera type of the whole project is the core's ``v2g.Cameras``. Pipeline code that takes cameras from a user
also accepts a plain ``(K, w2c)`` pair; :func:`camera_tensors` unpacks either and :func:`as_cameras` turns
either into ``v2g.Cameras``.

Convention:
    - ``K`` (B, 3, 3) in pixels for an image of ``height`` x ``width``; pixel index j has its centre at j + 0.5.
    - ``w2c`` (B, 4, 4) world-to-camera, OpenCV axes (x right, y down, z forward): ``X_cam = R X_w + t``.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor

import v2g
from v2g.errors import ShapeError

__all__ = ["as_cameras", "camera_tensors"]


def camera_tensors(cameras: Any) -> tuple[Tensor, Tensor]:
    """``(K (B, 3, 3), w2c (B, 4, 4))`` of a ``v2g.Cameras`` (or anything with ``.K``/``.w2c``) or a pair.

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


def as_cameras(cameras: Any, height: int, width: int) -> v2g.Cameras:
    """``cameras`` (a ``v2g.Cameras`` or a ``(K, w2c)`` pair) as ``v2g.Cameras`` for ``height`` x ``width`` images.

    Raises:
        ShapeError: see :func:`camera_tensors`, or a ``v2g.Cameras`` of another image size.
    """
    if isinstance(cameras, v2g.Cameras):
        if (cameras.height, cameras.width) != (int(height), int(width)):
            raise ShapeError(
                f"as_cameras: the cameras are for {cameras.height}x{cameras.width} images, expected "
                f"{int(height)}x{int(width)}; use cameras.resize().",
                expected=(int(height), int(width)),
                actual=(cameras.height, cameras.width),
            )
        return cameras
    K, w2c = camera_tensors(cameras)
    return v2g.Cameras(K, w2c, int(height), int(width))
