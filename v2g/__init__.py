"""v2g: Video-to-Geometry flow distillation for sparse-view 3D Gaussian Splatting."""

from __future__ import annotations

from v2g._version import __version__
from v2g.errors import ConfigError, DeviceError, MissingDependencyError, MissingWeightsError, ShapeError, V2GError

__all__ = sorted(
    [
        "ConfigError",
        "DeviceError",
        "MissingDependencyError",
        "MissingWeightsError",
        "ShapeError",
        "V2GError",
        "__version__",
    ]
)
