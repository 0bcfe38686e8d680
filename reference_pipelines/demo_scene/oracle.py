"""The demo scene's ground-truth oracle: ray-cast frames at any cameras, in the demo scene's world frame.

``demo_oracle`` has the signature every scene oracle has (``--oracle MODULE:CALLABLE``; see
:func:`v2g.reference_pipelines.restorers.oracle.load_oracle`)::

    rgb, depth = demo_oracle(K, w2c, height, width)
    # K (T, 3, 3), w2c (T, 4, 4): float64 numpy, OpenCV world-to-camera, pixel centres j + 0.5, dataset frame
    # rgb (T, H, W, 3) float32 in [0, 1]; depth (T, H, W) float32 camera z, 0 where empty

The dataset's images are this function's output at the dataset cameras, quantised to 8 bits. At coarser
cameras (smaller focal length, e.g. the pipeline's downscaled resolution) the colour is averaged over
``supersample**2`` rays per pixel with ``supersample = round(native focal / fx)`` (1 to 4), i.e. at the native
pixel density, so the oracle at a downscale factor of 2 equals the area-downscaled dataset images (no aliasing
mismatch between oracle pseudo-views and real views). Depth always comes from the pixel-centre ray.
"""

from __future__ import annotations

import numpy as np

from .generate import FOCAL_PER_WIDTH, NATIVE_WIDTH
from .geometry import _check_cameras, render_views

__all__ = ["demo_oracle"]


def demo_oracle(
    K: np.ndarray, w2c: np.ndarray, height: int, width: int, *, supersample: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth RGB and z-depth of the demo scene at T cameras (see the module docstring).

    Args:
        K: (T, 3, 3) float64 intrinsics in pixels.
        w2c: (T, 4, 4) float64 world-to-camera.
        height: H in pixels.
        width: W in pixels.
        supersample: rays per pixel side for the colour; None = the native pixel density (module docstring).

    Raises:
        ShapeError: K is not (T, 3, 3) or w2c not (T, 4, 4).
    """
    K, w2c = _check_cameras(K, w2c)
    if supersample is None:
        fx = float(np.median(K[:, 0, 0]))
        supersample = int(np.clip(round(FOCAL_PER_WIDTH * NATIVE_WIDTH / fx), 1, 4)) if fx > 0 else 1
    return render_views(K, w2c, int(height), int(width), supersample=supersample)
