"""The backend factory: :func:`make_renderer` and :func:`cuda_available`."""

from __future__ import annotations

import torch

from v2g.errors import ConfigError

from .protocol import Renderer

__all__ = ["cuda_available", "make_renderer"]


def cuda_available() -> bool:
    """True when a CUDA device is usable and gsplat imports (the conditions of the ``"cuda"`` backend)."""
    if not torch.cuda.is_available():
        return False
    try:
        import gsplat  # type: ignore[import-not-found]  # noqa: F401
    except Exception:  # noqa: BLE001 - a broken gsplat install raises ImportError, OSError or RuntimeError
        return False
    return True


def make_renderer(backend: str = "auto") -> Renderer:
    """Return a renderer for the named backend.

    Args:
        backend: ``"cpu"`` (our pure-PyTorch rasterizer; runs on any device, slow on GPU), ``"cuda"``
            (``gsplat.rasterization``; needs ``pip install 'v2g[cuda]'`` and CUDA tensors), or ``"auto"``
            (``"cuda"`` when :func:`cuda_available`, else ``"cpu"``).

    Returns:
        A callable implementing :class:`Renderer`.

    Raises:
        ConfigError: ``backend`` is not one of the three names.
        MissingDependencyError: ``"cuda"`` was asked for and gsplat is not installed.
    """
    if backend == "auto":
        backend = "cuda" if cuda_available() else "cpu"
    if backend == "cpu":
        from .cpu import CpuRenderer

        return CpuRenderer()
    if backend == "cuda":
        from .cuda import GsplatRenderer

        return GsplatRenderer()
    raise ConfigError(
        f"make_renderer: expected backend 'cpu', 'cuda' or 'auto', got {backend!r}.",
        expected=("cpu", "cuda", "auto"),
        actual=backend,
    )
