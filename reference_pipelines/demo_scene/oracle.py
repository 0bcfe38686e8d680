"""The demo scene's ground-truth oracle: ray-cast frames at any cameras, in the demo scene's world frame.

``demo_oracle`` has the signature every scene oracle has (``--oracle MODULE:CALLABLE``; see
:func:`v2g.reference_pipelines.restorers.oracle.load_oracle`)::

    rgb, depth = demo_oracle(K, w2c, height, width)
    # K (T, 3, 3), w2c (T, 4, 4) float64 numpy, OpenCV world-to-camera, pixel centres at j + 0.5, dataset frame
    # rgb (T, H, W, 3) float32 in [0, 1]; depth (T, H, W) float32 camera z, 0 where empty

The dataset's images are this function's output at the dataset cameras, quantised to 8 bits.
"""

from __future__ import annotations

import numpy as np

from .geometry import render_views

__all__ = ["demo_oracle"]


def demo_oracle(K: np.ndarray, w2c: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth RGB and z-depth of the demo scene at T cameras (see the module docstring).

    Raises:
        ShapeError: K is not (T, 3, 3) or w2c not (T, 4, 4).
    """
    return render_views(K, w2c, int(height), int(width))
