"""The CUDA backend: ``gsplat.rasterization`` behind the :class:`Renderer` protocol.

gsplat is an optional extra (``pip install 'v2g[cuda]'``, which also installs ``packaging``: gsplat imports it
without declaring it) and is imported lazily. The argument mapping (:func:`gsplat_arguments`) and the conversion of
gsplat's channels-last outputs (:func:`convert_gsplat_outputs`) are pure functions, so they are tested on CPU with a
stand-in for ``rasterization``.

Settings passed to gsplat (the ones the CPU backend implements): ``render_mode="RGB+ED"``, ``packed=False`` (so
``means2d`` and ``radii`` are dense (C, N, ...)), ``rasterize_mode="classic"``, ``eps2d=0.3``, ``radius_clip=0``,
``camera_model="pinhole"``, tile size 16.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from v2g.errors import DeviceError, MissingDependencyError, ShapeError

from .projection import EPS2D
from .protocol import RenderCall, RendererBase, RenderOutput

__all__ = ["GsplatRenderer", "convert_gsplat_outputs", "gsplat_arguments", "import_gsplat_rasterization"]

#: Depth is reported only where the accumulated opacity reaches this (elsewhere 0), as in the CPU backend.
DEPTH_ALPHA_MIN = 1e-6


def import_gsplat_rasterization() -> Callable[..., Any]:
    """Import ``gsplat.rasterization``.

    Raises:
        MissingDependencyError: gsplat (or its undeclared dependency ``packaging``) is not installed.
    """
    try:
        from gsplat import rasterization  # type: ignore[import-not-found]
    except ImportError as exc:  # ModuleNotFoundError for gsplat itself or for packaging
        missing = getattr(exc, "name", None) or "gsplat"
        raise MissingDependencyError(
            f"make_renderer('cuda'): could not import gsplat ({missing!r} is missing: {exc}); install the CUDA "
            "backend with pip install 'v2g[cuda]' (gsplat + packaging), or use make_renderer('cpu')."
        ) from exc
    return rasterization


def gsplat_arguments(call: RenderCall) -> dict[str, Any]:
    """The keyword arguments of ``gsplat.rasterization`` for one :class:`Renderer` call.

    Returns:
        A dict to call ``rasterization(**kwargs)`` with.
    """
    return {
        "means": call.means,
        "quats": call.quats,
        "scales": call.scales,
        "opacities": call.opacities,
        "colors": call.colors,
        "viewmats": call.viewmats,
        "Ks": call.Ks,
        "width": call.width,
        "height": call.height,
        "near_plane": call.near_plane,
        "far_plane": call.far_plane,
        "radius_clip": 0.0,
        "eps2d": EPS2D,
        "sh_degree": call.sh_degree,
        "packed": False,
        "tile_size": 16,
        "backgrounds": call.backgrounds,
        "render_mode": "RGB+ED",
        "rasterize_mode": "classic",
        "camera_model": "pinhole",
    }


def convert_gsplat_outputs(
    render_colors: Tensor, render_alphas: Tensor, meta: dict[str, Any], width: int, height: int
) -> RenderOutput:
    """Turn gsplat's ``(colors [C, H, W, 4], alphas [C, H, W, 1], meta)`` into a channels-first :class:`RenderOutput`.

    Args:
        render_colors: (C, H, W, 4) RGB and expected depth (render mode "RGB+ED").
        render_alphas: (C, H, W, 1) accumulated opacity.
        meta: gsplat's info dict with ``means2d`` (C, N, 2) and ``radii`` (C, N, 2) in gsplat >= 1.5 or (C, N)
            before.
        width: W.
        height: H.

    Returns:
        The :class:`RenderOutput`; depth is set to 0 where ``alpha < 1e-6`` (gsplat divides by ``max(alpha,
        1e-10)`` there).

    Raises:
        ShapeError: gsplat's outputs do not have the expected layout (e.g. not "RGB+ED").
    """
    c = render_colors.shape[0]
    if render_colors.shape != (c, height, width, 4) or render_alphas.shape != (c, height, width, 1):
        raise ShapeError(
            f"convert_gsplat_outputs: expected render_colors (C, {height}, {width}, 4) and render_alphas "
            f"(C, {height}, {width}, 1) from render_mode 'RGB+ED', got {tuple(render_colors.shape)} and "
            f"{tuple(render_alphas.shape)}.",
            expected=(c, height, width, 4),
            actual=tuple(render_colors.shape),
        )
    rgb = render_colors[..., :3].permute(0, 3, 1, 2)
    alpha = render_alphas.permute(0, 3, 1, 2)
    depth_ed = render_colors[..., 3:4].permute(0, 3, 1, 2)
    depth = torch.where(alpha >= DEPTH_ALPHA_MIN, depth_ed, torch.zeros_like(depth_ed))
    radii = meta["radii"]
    if radii.ndim == 3:  # gsplat >= 1.5: per-axis radii
        radii = radii.max(dim=-1).values
    return RenderOutput(
        rgb=rgb,
        depth=depth,
        alpha=alpha,
        means2d=meta["means2d"],
        radii=radii.to(torch.int32),
        width=width,
        height=height,
    )


@dataclass
class GsplatRenderer(RendererBase):
    """:class:`Renderer` backed by ``gsplat.rasterization`` (call it like any renderer; see ``Renderer.__call__``).

    Attributes:
        rasterization: the function to call; None imports ``gsplat.rasterization`` (and requires CUDA tensors).
            Tests pass a stand-in with gsplat's signature and return layout.
    """

    rasterization: Callable[..., Any] | None = None

    def __post_init__(self) -> None:
        self._real = self.rasterization is None
        self._fn: Callable[..., Any] = self.rasterization or import_gsplat_rasterization()

    def render(self, call: RenderCall) -> RenderOutput:
        """Render a validated call.

        Raises:
            DeviceError: the real gsplat is used and the tensors are not on a CUDA device.
        """
        if self._real and call.means.device.type != "cuda":
            raise DeviceError(
                f"GsplatRenderer: gsplat renders CUDA tensors only, got tensors on {call.means.device}; move them "
                "with .to('cuda') or use make_renderer('cpu')."
            )
        render_colors, render_alphas, meta = self._fn(**gsplat_arguments(call))
        return convert_gsplat_outputs(render_colors, render_alphas, meta, call.width, call.height)
