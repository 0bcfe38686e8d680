"""GSFixer adapter (``GVCLab/GSFixer``, ``Reconstruction/``): a GenFusion fork on graphdeco's dr_aa rasterizer.

Differences from :mod:`v2g.adapters.genfusion` (``docs/integration/gsfixer.md``):
    - capture: ``OutpaintBase.add_trainset(novel_views, repaired_rgb)`` gets one **49-frame** clip,
      ``repaired_rgb`` [49, 480, 720, 3] (channels last, CPU) with **full-resolution** ``CameraInfo`` cameras, so K is
      rescaled to the frames (``diag(720 / W, 480 / H, 1) K``). Frames 0 and 48 are the real reference images
      (recorded in ``clip_meta[clip_id]["reference_frames"]``); poses 15/16 and 32/33 coincide, and the core skips such
      zero-baseline pairs.
    - depth: dr_aa returns the expected **inverse** depth ``sum w / z`` without alpha. V2G renders an extra pass with
      override colours ``[z / s, 1, 0]`` on a black background through the host's ``render()`` (``separate_sh=False``;
      the values stay in [0, 1], so ``render()``'s clamp does not bite): ``D = s img[0] / img[1]``,
      ``alpha = img[1]``, exact, with gradients through the weights and z.
"""

from __future__ import annotations

from typing import Any

import pluggy
import torch

from v2g import V2GRegularizer
from v2g.errors import ShapeError
from v2g.hookspecs import hookimpl

from .genfusion import GenFusionAdapter
from .graphdeco import GraphdecoAdapter
from .render_host import CameraFactory

__all__ = ["GSFixerAdapter", "install"]


class GSFixerAdapter(GenFusionAdapter, GraphdecoAdapter):
    """V2G for GSFixer-style loops: GenFusion's capture, reset, loss and install; graphdeco's override-pass depth.

    Arguments as :class:`~v2g.adapters.graphdeco.GraphdecoAdapter` (``means_of``, ``render_kwargs`` with
    ``separate_sh=False`` by default).
    """

    host = "gsfixer"
    default_start_iteration = 1000  # args.py --start_diffusion_iter (the per-scene script passes 7000)
    capture_point = "gsfixer.extrapolation.outpaint.base.OutpaintBase.add_trainset"

    def frames_from_host(self, repaired_rgb: Any) -> torch.Tensor:
        """GSFixer's ``repaired_rgb`` [T, H, W, 3] in [0, 1] (channels last, ``sparse`` mode) -> (T, 3, H, W).

        GenFusion's [3, T, H, W] layout (the signature GSFixer's own ``OutpaintRotation.add_trainset`` kept) is
        accepted too when the last axis is not 3.
        """
        fn = f"{type(self).__name__}.capture"
        if isinstance(repaired_rgb, torch.Tensor) and repaired_rgb.ndim == 4 and repaired_rgb.shape[-1] == 3:
            return repaired_rgb.permute(0, 3, 1, 2)
        if isinstance(repaired_rgb, torch.Tensor) and repaired_rgb.ndim == 4 and repaired_rgb.shape[0] == 3:
            return repaired_rgb.permute(1, 0, 2, 3)
        shape = tuple(repaired_rgb.shape) if isinstance(repaired_rgb, torch.Tensor) else type(repaired_rgb)
        raise ShapeError(
            f"{fn}: expected GSFixer's repaired_rgb of shape (T, H, W, 3) (or GenFusion's (3, T, H, "
            f"W)), got {shape}.",
            expected="(T, H, W, 3)",
            actual=shape,
        )

    def capture(self, novel_views: Any, repaired_rgb: Any, **meta: Any) -> list[str]:
        """One 49-frame clip; frames 0 and T - 1 are recorded as the real reference images."""
        views = list(novel_views)
        meta.setdefault("reference_frames", (0, len(views) - 1))
        return super().capture(views, repaired_rgb, **meta)


def install(
    regularizer: V2GRegularizer | None = None,
    *,
    train_module: Any,
    outpaint_base: Any,
    regset: Any,
    plugin_manager: pluggy.PluginManager | None = None,
    drift_guard: Any = None,
    camera_factory: CameraFactory | None = None,
    start_iteration: int | None = None,
    no_clip_warn_steps: int = 50,
    no_update_warn_steps: int = 200,
    **names: Any,
) -> GSFixerAdapter:
    """Adds V2G to a GSFixer run without editing its code (same targets and options as
    :func:`v2g.adapters.genfusion.install`: the ``train`` module, ``gsfixer.extrapolation.outpaint.base.OutpaintBase``
    and ``RegSet``; V2G starts after the host's ``args.start_diffusion_iter``)."""
    adapter = GSFixerAdapter(
        regularizer,
        plugin_manager=plugin_manager,
        drift_guard=drift_guard,
        camera_factory=camera_factory,
        start_iteration=start_iteration,
        no_clip_warn_steps=no_clip_warn_steps,
        no_update_warn_steps=no_update_warn_steps,
    )
    adapter.install(train_module=train_module, outpaint_base=outpaint_base, regset=regset, **names)
    return adapter


@hookimpl
def v2g_adapter_info() -> dict[str, str]:
    """Entry-point discovery (group ``v2g``): what this adapter covers and where its guide is."""
    return {
        "name": "gsfixer",
        "host": "GSFixer (graphdeco renderer, 49-frame clips)",
        "install": "v2g.adapters.gsfixer:install",
        "docs": "docs/integration/gsfixer.md",
    }
