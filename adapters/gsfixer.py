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

from collections.abc import Callable
from typing import Any

import pluggy
import torch

from v2g import Cameras, V2GRegularizer
from v2g.errors import ShapeError

from .depth import depth_from_override, override_colours
from .genfusion import GenFusionAdapter
from .render_host import CameraFactory

__all__ = ["GSFixerAdapter", "install"]


def _means_of(gaussians: Any) -> torch.Tensor:
    return gaussians.get_xyz


class GSFixerAdapter(GenFusionAdapter):
    """V2G for GSFixer-style loops (see the module docstring; arguments as :class:`GenFusionAdapter`).

    Args:
        means_of: ``fn(gaussians) -> (N, 3)`` centres used for the override colours (default ``gaussians.get_xyz``).
    """

    host = "gsfixer"

    def __init__(self, regularizer: V2GRegularizer | None = None, *,
                 plugin_manager: pluggy.PluginManager | None = None, drift_guard: Any = None,
                 camera_factory: CameraFactory | None = None, render_kwargs: dict[str, Any] | None = None,
                 means_of: Callable[[Any], torch.Tensor] = _means_of) -> None:
        kwargs = {"separate_sh": False, **(render_kwargs or {})}
        super().__init__(regularizer, plugin_manager=plugin_manager, drift_guard=drift_guard,
                         camera_factory=camera_factory, render_kwargs=kwargs)
        self.means_of = means_of

    def frames_from_host(self, repaired_rgb: Any) -> torch.Tensor:
        """GSFixer's ``repaired_rgb`` [T, H, W, 3] in [0, 1] (channels last) -> (T, 3, H, W)."""
        fn = f"{type(self).__name__}.capture"
        if not isinstance(repaired_rgb, torch.Tensor) or repaired_rgb.ndim != 4 or repaired_rgb.shape[-1] != 3:
            shape = tuple(repaired_rgb.shape) if isinstance(repaired_rgb, torch.Tensor) else type(repaired_rgb)
            raise ShapeError(f"{fn}: expected GSFixer's repaired_rgb of shape (T, H, W, 3), got {shape}.",
                             expected="(T, H, W, 3)", actual=shape)
        return repaired_rgb.permute(0, 3, 1, 2)

    def capture(self, novel_views: Any, repaired_rgb: Any, **meta: Any) -> list[str]:
        """One 49-frame clip; frames 0 and T - 1 are recorded as the real reference images."""
        count = len(list(novel_views))
        meta.setdefault("reference_frames", (0, count - 1))
        return super().capture(novel_views, repaired_rgb, **meta)

    def _render_one(self, render: Callable[..., Any], gaussians: Any, pipe: Any, background: Any,
                    cameras: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
        view = self.camera_factory(cameras)
        colours, scale = override_colours(self.means_of(gaussians), view.world_view_transform)
        black = torch.zeros_like(background) if isinstance(background, torch.Tensor) else background
        pkg = render(view, gaussians, pipe, black, override_color=colours, **self.render_kwargs)
        image = pkg["render"] if isinstance(pkg, dict) else pkg[0]
        return depth_from_override(image, scale)


def install(regularizer: V2GRegularizer | None = None, *, train_module: Any, outpaint_base: Any, regset: Any,
            plugin_manager: pluggy.PluginManager | None = None, drift_guard: Any = None,
            camera_factory: CameraFactory | None = None, **names: str) -> GSFixerAdapter:
    """Adds V2G to a GSFixer run without editing its code (same targets as :func:`v2g.adapters.genfusion.install`:
    the ``train`` module, ``gsfixer.extrapolation.outpaint.base.OutpaintBase`` and ``RegSet``)."""
    adapter = GSFixerAdapter(regularizer, plugin_manager=plugin_manager, drift_guard=drift_guard,
                             camera_factory=camera_factory)
    return adapter.install(train_module=train_module, outpaint_base=outpaint_base, regset=regset, **names)
