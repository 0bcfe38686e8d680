"""gsplat-based trainers (``examples/simple_trainer.py``, Difix3D's ``simple_trainer_difix3d.py``).

gsplat is already in v2g's conventions (``viewmats`` world-to-camera OpenCV, pixel ``Ks``, +0.5 pixel centres), so
the adapter is a depth source and the manual patch of ``docs/integration/gsplat.md``:

    render_depth = render_depth_from_runner(runner)        # RGB+ED through the runner's own rasterize_splats
    loss = loss + adapter.loss(loss, render_depth)         # just before loss.backward() (simple_trainer.py L998)

Only the main render's ``info`` reaches ``strategy.step_pre_backward`` / ``step_post_backward``, so V2G's extra renders
change gradients, never densification statistics.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from v2g import Cameras
from v2g.hookspecs import hookimpl
from v2g.regularizer import RenderDepthFn

from .base import HostAdapter
from .depth import gsplat_depth

__all__ = ["GsplatAdapter", "render_depth_from_rasterize", "render_depth_from_runner"]


def render_depth_from_rasterize(
    rasterize: Callable[..., Any],
    *,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
    render_mode: str = "RGB+ED",
    **kwargs: Any,
) -> RenderDepthFn:
    """v2g ``render_depth`` over ``rasterize(camtoworlds=, Ks=, width=, height=, render_mode=, **kwargs)``.

    Args:
        rasterize: returns ``(render_colors [C, H, W, X], render_alphas [C, H, W, 1], info)`` like
            ``Runner.rasterize_splats``.
        device, dtype: where the cameras go (the splats' device).
        render_mode: ``"RGB+ED"`` (default) or ``"ED"``; ``"RGB+D"``/``"D"`` are divided by alpha.
        **kwargs: passed on (e.g. ``sh_degree``, ``near_plane``).
    """

    def render_depth(cameras: Cameras, requires_grad: bool) -> tuple[torch.Tensor, torch.Tensor]:
        cams = cameras.to(device=device, dtype=dtype)
        with torch.set_grad_enabled(bool(requires_grad)):
            colors, alphas, _ = rasterize(
                camtoworlds=cams.c2w,
                Ks=cams.K,
                width=cams.width,
                height=cams.height,
                render_mode=render_mode,
                **kwargs,
            )
            return gsplat_depth(colors, alphas, render_mode=render_mode)

    return render_depth


def render_depth_from_runner(runner: Any, **kwargs: Any) -> RenderDepthFn:
    """:func:`render_depth_from_rasterize` over a gsplat ``Runner`` (``runner.rasterize_splats``, ``runner.splats``)."""
    means = runner.splats["means"]
    return render_depth_from_rasterize(runner.rasterize_splats, device=means.device, **kwargs)


class GsplatAdapter(HostAdapter):
    """V2G for gsplat trainers through the manual patch (``clip_restored``, ``pseudo_views_reset``, ``loss``)."""

    host = "gsplat"


@hookimpl
def v2g_adapter_info() -> dict[str, str]:
    """Entry-point discovery (group ``v2g``): what this adapter covers and where its guide is."""
    return {
        "name": "gsplat",
        "host": "gsplat simple_trainer (manual patch)",
        "install": "",
        "docs": "docs/integration/gsplat.md",
    }
