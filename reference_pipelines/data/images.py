"""Reading a scene's photographs as RGB float images in [0, 1], whatever their channels and bit depth.

OpenCV reads the file unchanged; the result is converted to 3-channel RGB float32 in [0, 1]:

- 8-bit RGB: divided by 255 (no conversion reported);
- grayscale (and grayscale + alpha): the gray channel is repeated to RGB;
- RGBA: the alpha channel is dropped (not composited: the renderer has no background model for it);
- 16-bit: divided by 65535;
- 32-bit float: kept, when its values lie in [0, 1] (else an error: a float image in other units cannot be
  guessed).

Each conversion is reported by name (:func:`read_image` returns it) so that a scene warns **once**, listing
every kind it converted (:func:`conversion_warning`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from v2g.errors import ConfigError

__all__ = ["CONVERSIONS", "conversion_warning", "read_image"]

CONVERSIONS = {
    "grayscale": "grayscale repeated to RGB",
    "rgba": "RGBA with the alpha channel dropped (not composited)",
    "16-bit": "16-bit scaled by 1/65535",
    "float": "32-bit float kept as is",
}


def read_image(path: Path) -> tuple[np.ndarray, tuple[str, ...]]:
    """Image ``path`` as (H, W, 3) float32 RGB in [0, 1], and the conversions made (:data:`CONVERSIONS` keys).

    Raises:
        ConfigError: OpenCV cannot read the file, it has an unsupported channel count or dtype, or a float
            image has values outside [0, 1].
    """
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ConfigError(f"read_colmap: OpenCV cannot read the image {path}.", actual=str(path))
    notes: list[str] = []
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2 or img.shape[2] == 2:  # gray, or gray + alpha
        img = np.repeat((img if img.ndim == 2 else img[..., 0])[..., None], 3, axis=2)
        notes.append("grayscale")
    elif img.shape[2] == 4:
        img = img[..., :3]
        notes.append("rgba")
    elif img.shape[2] != 3:
        raise ConfigError(
            f"read_colmap: {path} has {img.shape[2]} channels; expected gray, RGB or RGBA.",
            actual=img.shape[2],
        )
    img = img[..., ::-1]  # OpenCV's BGR -> RGB
    if img.dtype == np.uint8:
        out = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        out = img.astype(np.float32) / 65535.0
        notes.append("16-bit")
    elif img.dtype == np.float32:
        if not (np.isfinite(img).all() and float(img.min()) >= 0.0 and float(img.max()) <= 1.0):
            raise ConfigError(
                f"read_colmap: {path} is a float image with values outside [0, 1] (or non-finite); save it "
                "as 8- or 16-bit, or scale it to [0, 1].",
                actual=str(path),
            )
        out = img.astype(np.float32)
        notes.append("float")
    else:
        raise ConfigError(
            f"read_colmap: {path} has pixel type {img.dtype}; expected 8- or 16-bit integers or float32 in "
            "[0, 1].",
            actual=str(img.dtype),
        )
    return np.ascontiguousarray(out), tuple(notes)


def conversion_warning(counts: Mapping[str, int], examples: Sequence[Path], total: int) -> str:
    """The one warning of a scene whose images needed conversions: how many of each kind, and examples.

    Args:
        counts: conversion key -> number of images it was applied to.
        examples: a few converted files.
        total: the number of images read.
    """
    kinds = ", ".join(f"{n} {CONVERSIONS[k]}" for k, n in counts.items())
    return (
        f"read_colmap: converted images to RGB in [0, 1] (of {total} read: {kinds}; e.g. "
        f"{', '.join(str(p) for p in examples[:2])}). Convert them to 8-bit RGB to silence this."
    )
