"""Gaussian-splat renderer backends of the reference pipeline (see ``docs/renderer.md``).

``make_renderer("cpu" | "cuda" | "auto")`` returns a callable implementing :class:`Renderer`; both backends use
gsplat's constants and return a :class:`RenderOutput` in the same channels-first layout.
"""

from __future__ import annotations

from .factory import cuda_available, make_renderer
from .protocol import Renderer, RenderOutput

__all__ = ["RenderOutput", "Renderer", "cuda_available", "make_renderer"]
