"""The exception hierarchy of v2g.

Every error subclasses :class:`V2GError` and a builtin, so a user's ``except ValueError`` keeps working. Shape and
config errors carry ``expected`` and ``actual`` attributes for programmatic handling.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ConfigError",
    "DeviceError",
    "InputError",
    "MissingDependencyError",
    "MissingWeightsError",
    "ShapeError",
    "V2GError",
]


class V2GError(Exception):
    """Base class of every error raised by v2g.

    Args:
        message: the full, human-readable message (names the argument, what was expected, what was got, the fix).
        expected: what the check expected (a shape, a dtype, a range), when it makes sense.
        actual: what the check got.
    """

    def __init__(self, message: str, *, expected: Any = None, actual: Any = None) -> None:
        super().__init__(message)
        self.expected = expected
        self.actual = actual


class ShapeError(V2GError, ValueError):
    """A tensor has the wrong shape, dtype or layout."""


class ConfigError(V2GError, ValueError):
    """A configuration value or argument is out of its documented range."""


class InputError(V2GError, ValueError):
    """Input data (restored frames, depth, weights) has invalid values: non-finite, out of range or degenerate."""


class DeviceError(V2GError, RuntimeError):
    """Tensors are on different devices, or a device path is unavailable."""


class MissingDependencyError(V2GError, ImportError):
    """An optional extra is not installed; the message names the ``pip install`` that fixes it."""


class MissingWeightsError(V2GError, FileNotFoundError):
    """Model weights were not given or not found locally (v2g never downloads weights)."""
