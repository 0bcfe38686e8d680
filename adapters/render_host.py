"""``RenderHostAdapter``: shared machinery for hosts with a graphdeco-family ``render(viewpoint_camera, pc, pipe,
bg_color, ...)`` (GenFusion's 2DGS, GSFixer's dr_aa, guidedvd's confidence rasterizer, upstream 3DGS).

- Render context: ``install`` wraps the host module's ``render`` name so that each host render call records the
  current Gaussians, ``pipe`` and background; :attr:`render_depth` then renders V2G's pair views with the host's own
  (unwrapped) ``render`` at cameras built by ``camera_factory`` and converts the output with the host's depth
  convention (:meth:`_render_one`, one per host).
- Loss: the host's training function runs inside :func:`~v2g.adapters._install.loss_scope`, so its single
  ``loss.backward()`` back-propagates ``loss + V2G``. Each scalar backward is one host iteration: the count starts
  from :meth:`RenderHostAdapter.iteration_base` of the call (GenFusion's ``train(start_iter, end_iter)``), and the
  host's own pseudo-view start is read by :meth:`RenderHostAdapter.host_start` from the call's arguments.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import pluggy
import torch

from v2g import Cameras, V2GRegularizer

from ._install import loss_scope
from .base import HostAdapter
from .conventions import graphdeco_view
from .depth import HostRenderDepth, surfel_depth

__all__ = ["CameraFactory", "RenderHostAdapter"]

CameraFactory = Callable[[Cameras], Any]


def _device_of(*objects: Any) -> torch.device | None:
    for obj in objects:
        if isinstance(obj, torch.Tensor):
            return obj.device
    return None


class RenderHostAdapter(HostAdapter):
    """A :class:`~v2g.adapters.base.HostAdapter` whose depth comes from the host's ``render()``.

    Args:
        regularizer, plugin_manager, drift_guard: as :class:`~v2g.adapters.base.HostAdapter`.
        camera_factory: ``fn(cameras) -> host camera`` for one camera; default a
            :class:`~v2g.adapters.conventions.GraphdecoView` (the fields a graphdeco-family ``render()`` reads, with a
            shifted projection for an off-centre K). Pass e.g. ``lambda c: SampleCamera(CameraInfo(uid=0,
            colmapid=0, image_name="", image_path="", **camera_info_kwargs(c)))`` to use the host's own class.
        render_kwargs: extra keyword arguments for the host's ``render()`` in V2G's renders.
        **watch: ``start_iteration``, ``no_clip_warn_steps``, ``no_update_warn_steps`` of
            :class:`~v2g.adapters.base.HostAdapter`.
    """

    def __init__(
        self,
        regularizer: V2GRegularizer | None = None,
        *,
        plugin_manager: pluggy.PluginManager | None = None,
        drift_guard: Any = None,
        camera_factory: CameraFactory | None = None,
        render_kwargs: dict[str, Any] | None = None,
        **watch: Any,
    ) -> None:
        super().__init__(regularizer, plugin_manager=plugin_manager, drift_guard=drift_guard, **watch)
        self.camera_factory: CameraFactory = camera_factory if camera_factory is not None else graphdeco_view
        self.render_kwargs = dict(render_kwargs or {})
        self._context: tuple[Any, ...] | None = None

    # -- depth -----------------------------------------------------------------------------------------------------
    def _render_one(
        self, render: Callable[..., Any], gaussians: Any, pipe: Any, background: Any, cameras: Cameras
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Depth and alpha (1, 1, H, W) of one camera; default 2DGS ``surf_depth`` / ``rend_alpha``."""
        return surfel_depth(
            render(self.camera_factory(cameras), gaussians, pipe, background, **self.render_kwargs)
        )

    def depth_source(
        self, render: Callable[..., Any], gaussians: Any, pipe: Any, background: Any
    ) -> HostRenderDepth:
        """v2g ``render_depth`` from the host's ``render`` and its current Gaussians, ``pipe`` and background."""
        device = _device_of(background, getattr(gaussians, "get_xyz", None))

        def render_one(cameras: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
            return self._render_one(render, gaussians, pipe, background, cameras.to(device=device))

        return HostRenderDepth(render_one)

    def remember(self, render: Callable[..., Any], gaussians: Any, pipe: Any, background: Any) -> None:
        """Points :attr:`render_depth` at the host's current render context (``install`` does it on every render;
        a manual patch calls it once with the host's ``render``, Gaussians, ``pipe`` and background)."""
        context = (render, gaussians, pipe, background)
        if self._context is None or any(a is not b for a, b in zip(context, self._context)):
            self._context = context
            self.check_gaussians(gaussians)
            self.render_depth = self.depth_source(*context)

    # -- wrappers for install ----------------------------------------------------------------------------------
    def _spy_render(self, original: Callable[..., Any]) -> Callable[..., Any]:
        try:
            names = list(inspect.signature(original).parameters)[:4]
        except (TypeError, ValueError):
            names = []

        def render(*args: Any, **kwargs: Any) -> Any:
            values = list(args[:4]) + [kwargs.get(n) for n in names[len(args) : 4]]
            if len(values) == 4 and all(v is not None for v in values[1:]):
                self.remember(original, values[1], values[2], values[3])
            return original(*args, **kwargs)

        return render

    def _extra_term(self, loss: torch.Tensor) -> torch.Tensor | None:
        return self.step_term(loss)

    def iteration_base(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> int | None:
        """The host iteration before the first step of a training call (None: continue the count)."""
        return None

    def host_start(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> int | None:
        """The host's own pseudo-view start, read from a training call's arguments (None: unknown)."""
        return None

    def _scoped(self, original: Callable[..., Any]) -> Callable[..., Any]:
        def run(*args: Any, **kwargs: Any) -> Any:
            base, start = self.iteration_base(args, kwargs), self.host_start(args, kwargs)
            if base is not None:
                self.iteration = int(base)
            if start is not None:
                self.host_start_iteration = int(start)
            with loss_scope(self._extra_term):
                return original(*args, **kwargs)

        return run

    @staticmethod
    def _after(original: Callable[..., Any], then: Callable[..., Any]) -> Callable[..., Any]:
        def run(*args: Any, **kwargs: Any) -> Any:
            result = original(*args, **kwargs)
            then(*args, **kwargs)
            return result

        return run
