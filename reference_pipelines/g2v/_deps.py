"""Lazy imports of the optional extra ``g2v`` (diffusers, transformers, accelerate, safetensors)."""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType
from typing import Any

from v2g.errors import MissingDependencyError, MissingWeightsError

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "load_local_model", "require"]

_HINT = "pip install 'v2g[g2v]'"


def require(module: str, *, what: str = "G2V") -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependencyError` naming the extra that provides it.

    Args:
        module: a dotted module name, e.g. ``"diffusers"`` or ``"transformers"``.
        what: the feature that needs it, for the message.

    Returns:
        The imported module.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no branch - the message is the point
        raise MissingDependencyError(
            f"{what} needs the optional dependency {module!r}, which is not importable ({exc}). Fix: {_HINT}."
        ) from exc


IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def load_local_model(path: str | Path | None, auto_class: str, *, what: str, flag: str, example: str) -> Any:
    """Load a transformers model from a local folder (never downloads).

    Args:
        path: the folder (with ``config.json`` and weights).
        auto_class: the transformers class to load with, e.g. ``"AutoModel"``.
        what: the component, for messages.
        flag: the CLI flag that gives the path, for the fix hint.
        example: an example checkpoint name, for the message.

    Raises:
        MissingWeightsError: ``path`` is None or has no ``config.json``.
        MissingDependencyError: transformers is not installed.
    """
    if path is None or not (Path(path) / "config.json").is_file():
        raise MissingWeightsError(
            f"{what}: no model at {str(path) if path is not None else None!r} (expected a local transformers folder "
            f"with config.json and weights, e.g. a {example} snapshot); pass {flag} PATH."
        )
    transformers = require("transformers", what=what)
    return getattr(transformers, auto_class).from_pretrained(str(path), local_files_only=True)
