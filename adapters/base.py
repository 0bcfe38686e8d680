"""``HostAdapter``: the bridge from a host's lifecycle to v2g's pluggy hooks, shared by every host module.

Both ways in use it: ``install(...)`` wraps the host's functions at run time and calls these methods; the manual patch
(``docs/integration/<host>.md``) calls them from a few added lines. Either way the host's events become hook calls on
one plugin manager:

- :meth:`HostAdapter.clip_restored` -> ``v2g_clip_restored(frames, cameras, clip_id)`` (through the optional
  :class:`~v2g.adapters.drift.PoseDriftGuard`);
- :meth:`HostAdapter.pseudo_views_reset` -> ``v2g_pseudo_views_reset()``;
- :meth:`HostAdapter.loss` -> ``sum(v2g_before_backward(base_loss, render_depth))``.

The adapter is itself a plugin: it answers ``v2g_render_depth`` with the host's current depth source, so
``reg.step()`` without ``render_depth`` works too.
"""

from __future__ import annotations

import warnings
from typing import Any

import pluggy
import torch

from v2g import Cameras, V2GRegularizer, get_plugin_manager, hookimpl
from v2g.errors import ConfigError, ShapeError
from v2g.regularizer import RenderDepthFn

from ._install import Installation

__all__ = ["HostAdapter", "V2GAdapterWarning"]


class V2GAdapterWarning(UserWarning):
    """A host setting silently changes what V2G does (see ``docs/adapters.md``, "Warnings")."""


SPARSE_ADAM_MESSAGE = (
    "graphdeco's SparseGaussianAdam steps only the Gaussians visible in the main view (visible=radii>0): V2G's "
    "gradients for Gaussians outside the main view are dropped. Train with the default Adam "
    "(--optimizer_type default) to let V2G move them, or accept the reduced effect.")


class HostAdapter:
    """Announces a host's restored clips, pseudo-view resets and loss to v2g's hooks.

    Args:
        regularizer: the :class:`v2g.V2GRegularizer` to register on the plugin manager (optional when the manager
            already carries one or another ``v2g_before_backward`` implementation).
        plugin_manager: the manager to announce on; default a new one without entry-point autoload.
        drift_guard: optional :class:`~v2g.adapters.drift.PoseDriftGuard` that splits restored clips at pairs whose
            teacher flow disagrees globally with the geometry (pose drift).

    Attributes:
        render_depth: the host's current depth source ``fn(cameras, requires_grad) -> (depth, alpha)``; ``install``
            keeps it up to date, a manual patch sets it (or passes ``render_depth`` to :meth:`loss`).
        round: restoration rounds seen (incremented by each reset); clip ids are ``"r<round>/c<k>"``.
        clip_meta: per clip id, host facts recorded at capture (e.g. GSFixer's reference frames).
    """

    host = "generic"

    def __init__(self, regularizer: V2GRegularizer | None = None, *,
                 plugin_manager: pluggy.PluginManager | None = None, drift_guard: Any = None) -> None:
        pm = plugin_manager if plugin_manager is not None else get_plugin_manager(autoload=False)
        if regularizer is not None and not pm.is_registered(regularizer):
            pm.register(regularizer)
        self.plugin_manager = pm
        self.regularizer = regularizer
        self.drift_guard = drift_guard
        self.render_depth: RenderDepthFn | None = None
        self.round = 0
        self.clip_meta: dict[str, dict[str, Any]] = {}
        self._clips_in_round = 0
        self._installation: Installation | None = None
        self._warned: set[str] = set()
        pm.register(self)  # last: pluggy reads every attribute while registering

    # -- plugin side ---------------------------------------------------------------------------------------------
    @hookimpl
    def v2g_render_depth(self, cameras: Cameras, requires_grad: bool) -> Any:
        if self.render_depth is None:
            return None
        return self.render_depth(cameras, requires_grad)

    # -- lifecycle announcements ---------------------------------------------------------------------------------
    def clip_restored(self, frames: torch.Tensor, cameras: Cameras, clip_id: str | None = None,
                      **meta: Any) -> list[str]:
        """Announces one restored clip in frame order; returns the clip id(s) announced.

        Args:
            frames: (T, 3, H, W) restored frames in [0, 1] (clamped here; any float dtype, any device).
            cameras: T cameras at H x W.
            clip_id: default ``"r<round>/c<k>"``.
            **meta: host facts kept in :attr:`clip_meta` under the clip id.
        """
        fn = f"{type(self).__name__}.clip_restored"
        if not isinstance(frames, torch.Tensor) or frames.ndim != 4 or frames.shape[1] != 3:
            shape = tuple(frames.shape) if isinstance(frames, torch.Tensor) else type(frames).__name__
            raise ShapeError(f"{fn}: expected frames of shape (T, 3, H, W), got {shape}.", expected="(T, 3, H, W)",
                             actual=shape)
        if not isinstance(cameras, Cameras):
            raise ConfigError(f"{fn}: expected cameras to be v2g.Cameras, got {type(cameras).__name__}.")
        if clip_id is None:
            clip_id = f"r{self.round}/c{self._clips_in_round}"
        self._clips_in_round += 1
        frames = frames.detach().float().clamp(0.0, 1.0)
        pieces = [(frames, cameras, clip_id)]
        if self.drift_guard is not None:
            if self.render_depth is None:
                self.warn_once("drift-no-depth", "PoseDriftGuard: no depth source is known yet (the host has not "
                               "rendered); the clip is announced unchecked.")
            else:
                pieces = self.drift_guard.split(frames, cameras, clip_id, render_depth=self.render_depth)
        announced = []
        for piece_frames, piece_cameras, piece_id in pieces:
            self.plugin_manager.hook.v2g_clip_restored(frames=piece_frames, cameras=piece_cameras, clip_id=piece_id)
            self.clip_meta[piece_id] = dict(meta)
            announced.append(piece_id)
        return announced

    def pseudo_views_reset(self) -> None:
        """Announces that the host dropped its pseudo-views (a new restoration round begins)."""
        self.plugin_manager.hook.v2g_pseudo_views_reset()
        self.clip_meta.clear()
        self.round += 1
        self._clips_in_round = 0

    def loss(self, base_loss: torch.Tensor, render_depth: RenderDepthFn | None = None) -> torch.Tensor:
        """The V2G term to add to the host's loss just before its ``backward()``.

        Args:
            base_loss: the host's scalar loss of this step (its value sets the 0.9 cap; detached here).
            render_depth: depth source for this step; default :attr:`render_depth`.

        Returns:
            A scalar tensor (a zero when no hook contributes).

        Raises:
            ConfigError: no depth source given or known.
        """
        fn = f"{type(self).__name__}.loss"
        render = render_depth if render_depth is not None else self.render_depth
        if render is None:
            raise ConfigError(f"{fn}: no depth source; pass render_depth=fn(cameras, requires_grad) or set "
                              "adapter.render_depth (install() sets it from the host's render calls).")
        if not isinstance(base_loss, torch.Tensor):
            base_loss = torch.as_tensor(float(base_loss))
        results = self.plugin_manager.hook.v2g_before_backward(base_loss=base_loss.detach(), render_depth=render)
        total = torch.zeros((), dtype=base_loss.dtype, device=base_loss.device)
        for term in results:
            if term is not None:
                total = total + term.to(device=base_loss.device)
        return total

    # -- installation ------------------------------------------------------------------------------------------------
    @property
    def installed(self) -> bool:
        return self._installation is not None and self._installation.active

    def _begin_install(self) -> Installation:
        if self.installed:
            raise ConfigError(f"{type(self).__name__}: already installed; call uninstall() first.")
        self._installation = Installation()
        return self._installation

    def uninstall(self) -> None:
        """Restores every wrapped host function exactly (idempotent). The adapter stays usable manually."""
        if self._installation is not None:
            self._installation.uninstall()
            self._installation = None

    # -- warnings ------------------------------------------------------------------------------------------------------
    def warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(f"v2g.adapters.{self.host}: {message}", V2GAdapterWarning, stacklevel=3)

    def check_gaussians(self, gaussians: Any) -> None:
        """Warns once when the host's optimiser drops V2G gradients (graphdeco ``SparseGaussianAdam``)."""
        optimizer = getattr(gaussians, "optimizer", None)
        if (getattr(gaussians, "optimizer_type", None) == "sparse_adam"
                or type(optimizer).__name__ == "SparseGaussianAdam"):
            self.warn_once("sparse-adam", SPARSE_ADAM_MESSAGE)
