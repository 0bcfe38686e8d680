"""Upstream 3DGS (``graphdeco-inria/gaussian-splatting``, dr_aa rasterizer) and forks without a restoration loop.

Upstream has no pseudo-views, so there is nothing to wrap: the manual patch of ``docs/integration/graphdeco.md``
announces the clips of whatever restoration the user adds (with graphdeco camera objects, e.g. ``MiniCam``) and adds
the V2G term before ``loss.backward()`` in ``train.py``. Depth comes from the extra override-colour pass (dr_aa
renders inverse depth without alpha; see :mod:`v2g.adapters.depth`).

Warnings: with ``--optimizer_type sparse_adam`` the ``SparseGaussianAdam`` step (``visible=radii>0`` of the main
view) drops V2G's gradients for Gaussians the main view does not see (warned once); densification reads only the
main render's ``viewspace_points``, so V2G's renders never change densification statistics.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy
import torch

from v2g import Cameras, V2GRegularizer
from v2g.hookspecs import hookimpl

from .conventions import cameras_from_graphdeco
from .depth import override_pass
from .render_host import CameraFactory, RenderHostAdapter

__all__ = ["GraphdecoAdapter", "means_of_graphdeco"]


def means_of_graphdeco(gaussians: Any) -> torch.Tensor:
    """(N, 3) centres of a graphdeco ``GaussianModel`` (``get_xyz``)."""
    return gaussians.get_xyz


class GraphdecoAdapter(RenderHostAdapter):
    """V2G for graphdeco-style trainers through the manual patch.

    Args:
        regularizer, plugin_manager, drift_guard, camera_factory: as
            :class:`~v2g.adapters.render_host.RenderHostAdapter`.
        render_kwargs: extra ``render()`` arguments (default ``separate_sh=False``, needed with override colours).
        means_of: ``fn(gaussians) -> (N, 3)`` centres (default ``gaussians.get_xyz``).
        **watch: ``start_iteration``, ``no_clip_warn_steps``, ``no_update_warn_steps``
            (:class:`~v2g.adapters.base.HostAdapter`).
    """

    host = "graphdeco"

    def __init__(
        self,
        regularizer: V2GRegularizer | None = None,
        *,
        plugin_manager: pluggy.PluginManager | None = None,
        drift_guard: Any = None,
        camera_factory: CameraFactory | None = None,
        render_kwargs: dict[str, Any] | None = None,
        means_of: Callable[[Any], torch.Tensor] = means_of_graphdeco,
        **watch: Any,
    ) -> None:
        super().__init__(
            regularizer,
            plugin_manager=plugin_manager,
            drift_guard=drift_guard,
            camera_factory=camera_factory,
            render_kwargs={"separate_sh": False, **(render_kwargs or {})},
            **watch,
        )
        self.means_of = means_of

    def capture_views(self, frames: torch.Tensor, views: Any, **meta: Any) -> list[str]:
        """One restored clip: frames (T, 3, H, W) in [0, 1] and its T graphdeco camera objects, in frame order."""
        cameras = cameras_from_graphdeco(views, size=(frames.shape[-2], frames.shape[-1]))
        return self.clip_restored(frames, cameras, **meta)

    def _render_one(
        self, render: Callable[..., Any], gaussians: Any, pipe: Any, background: Any, cameras: Cameras
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return override_pass(
            render,
            self.camera_factory(cameras),
            gaussians,
            pipe,
            background,
            self.means_of(gaussians),
            **self.render_kwargs,
        )


@hookimpl
def v2g_adapter_info() -> dict[str, str]:
    """Entry-point discovery (group ``v2g``): what this adapter covers and where its guide is."""
    return {
        "name": "graphdeco",
        "host": "graphdeco-inria gaussian-splatting (manual patch)",
        "install": "",
        "docs": "docs/integration/graphdeco.md",
    }
