"""``HostAdapter``: the bridge from a host's lifecycle to v2g's pluggy hooks, shared by every host module.

Both ways in use it: ``install(...)`` wraps the host's functions at run time and calls these methods; the manual patch
(``docs/integration/<host>.md``) calls them from a few added lines. Either way the host's events become hook calls on
one plugin manager:

- :meth:`HostAdapter.clip_restored` -> ``v2g_clip_restored(frames, cameras, clip_id)`` (through the optional
  :class:`~v2g.adapters.drift.PoseDriftGuard`);
- :meth:`HostAdapter.pseudo_views_reset` -> ``v2g_pseudo_views_reset()``;
- :meth:`HostAdapter.loss` -> ``sum(v2g_before_backward(base_loss, render_depth))``, from the host's own
  pseudo-view start (``start_iteration``) on.

Silent no-ops are made loud (one :class:`V2GAdapterWarning` each, naming the host point and the likely cause): a
reset followed by ``no_clip_warn_steps`` steps without a captured clip, and no V2G update in the
``no_update_warn_steps`` steps after the host's pseudo-view phase began.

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
    "(--optimizer_type default) to let V2G move them, or accept the reduced effect."
)


class HostAdapter:
    """Announces a host's restored clips, pseudo-view resets and loss to v2g's hooks.

    Args:
        regularizer: the :class:`v2g.V2GRegularizer` to register on the plugin manager (optional when the manager
            already carries one or another ``v2g_before_backward`` implementation).
        plugin_manager: the manager to announce on; default a new one without entry-point autoload.
        drift_guard: optional :class:`~v2g.adapters.drift.PoseDriftGuard` that splits restored clips at pairs whose
            teacher flow disagrees globally with the geometry (pose drift).
        start_iteration: V2G adds its term from host iteration ``start_iteration + 1`` on; default (None) the
            host's own pseudo-view start, read from the host's arguments when ``install()`` wraps it (GenFusion and
            GSFixer ``start_diffusion_iter``, guidedvd ``start_sample_pseudo``), else :attr:`default_start_iteration`.
        no_clip_warn_steps: warn once when this many steps follow a reset without a captured clip.
        no_update_warn_steps: warn once when V2G has not updated in this many steps after ``start_iteration``.

    Attributes:
        render_depth: the host's current depth source ``fn(cameras, requires_grad) -> (depth, alpha)``; ``install``
            keeps it up to date, a manual patch sets it (or passes ``render_depth`` to :meth:`loss`).
        round: restoration rounds seen (incremented by each reset); clip ids are ``"r<round>/c<k>"``.
        clip_meta: per clip id, host facts recorded at capture (e.g. GSFixer's reference frames).
        iteration: the host iteration of the latest loss call (counted by ``install()``, or passed to :meth:`loss`).
        clips_captured, updates: clips announced and V2G terms with a gradient so far (for the no-op warnings).
    """

    host = "generic"
    #: the host's own pseudo-view start when its arguments cannot be read
    default_start_iteration = 0
    #: where clips are captured, the reset is seen and the loss is added (for messages; install() refines them)
    capture_point = "the capture call (adapter.clip_restored)"
    reset_point = "adapter.pseudo_views_reset()"
    capture_hint = "the host's capture class or method"

    def __init__(
        self,
        regularizer: V2GRegularizer | None = None,
        *,
        plugin_manager: pluggy.PluginManager | None = None,
        drift_guard: Any = None,
        start_iteration: int | None = None,
        no_clip_warn_steps: int = 50,
        no_update_warn_steps: int = 200,
    ) -> None:
        for name, value in (
            ("no_clip_warn_steps", no_clip_warn_steps),
            ("no_update_warn_steps", no_update_warn_steps),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(
                    f"{type(self).__name__}: expected {name} to be a positive int, got {value!r}."
                )
        if start_iteration is not None and (
            isinstance(start_iteration, bool) or not isinstance(start_iteration, int) or start_iteration < 0
        ):
            raise ConfigError(
                f"{type(self).__name__}: expected start_iteration to be None or an int >= 0, got "
                f"{start_iteration!r}."
            )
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
        self.start_iteration = start_iteration
        self.no_clip_warn_steps, self.no_update_warn_steps = no_clip_warn_steps, no_update_warn_steps
        self.host_start_iteration: int | None = None  # read from the host's arguments by install()
        self.iteration = 0
        self.steps_seen = 0
        self.clips_captured = 0
        self.updates = 0
        self._awaiting_clip_since: int | None = None
        pm.register(self)  # last: pluggy reads every attribute while registering

    # -- plugin side ---------------------------------------------------------------------------------------------
    @hookimpl
    def v2g_render_depth(self, cameras: Cameras, requires_grad: bool) -> Any:
        if self.render_depth is None:
            return None
        return self.render_depth(cameras, requires_grad)

    # -- lifecycle announcements ---------------------------------------------------------------------------------
    def clip_restored(
        self, frames: torch.Tensor, cameras: Cameras, clip_id: str | None = None, **meta: Any
    ) -> list[str]:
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
            raise ShapeError(
                f"{fn}: expected frames of shape (T, 3, H, W), got {shape}.",
                expected="(T, 3, H, W)",
                actual=shape,
            )
        if not isinstance(cameras, Cameras):
            raise ConfigError(f"{fn}: expected cameras to be v2g.Cameras, got {type(cameras).__name__}.")
        if clip_id is None:
            clip_id = f"r{self.round}/c{self._clips_in_round}"
        self._clips_in_round += 1
        frames = frames.detach().float().clamp(0.0, 1.0)
        pieces = [(frames, cameras, clip_id)]
        if self.drift_guard is not None:
            if self.render_depth is None:
                self.warn_once(
                    "drift-no-depth",
                    "PoseDriftGuard: no depth source is known yet (the host has not "
                    "rendered); the clip is announced unchecked.",
                )
            else:
                pieces = self.drift_guard.split(frames, cameras, clip_id, render_depth=self.render_depth)
        announced = []
        for piece_frames, piece_cameras, piece_id in pieces:
            self.plugin_manager.hook.v2g_clip_restored(
                frames=piece_frames, cameras=piece_cameras, clip_id=piece_id
            )
            self.clip_meta[piece_id] = dict(meta)
            announced.append(piece_id)
        self.clips_captured += 1
        self._awaiting_clip_since = None
        if self.round >= 2 and self.steps_seen == 0:
            self.warn_once(
                "no-loss",
                f"clips of {self.round} restoration rounds were captured but the loss hook has "
                "never run: the host's training step did not reach adapter.loss (with install(): no "
                "scalar loss.backward() inside the wrapped training function; a host that calls "
                "torch.autograd.backward or backs up twice per step needs the manual patch).",
            )
        return announced

    def pseudo_views_reset(self) -> None:
        """Announces that the host dropped its pseudo-views (a new restoration round begins)."""
        self.plugin_manager.hook.v2g_pseudo_views_reset()
        self.clip_meta.clear()
        self.round += 1
        self._clips_in_round = 0
        self.expect_clip()

    def expect_clip(self) -> None:
        """Marks that a restored clip should arrive soon (a reset, or a new trajectory was prepared)."""
        if self._awaiting_clip_since is None:
            self._awaiting_clip_since = self.iteration

    @property
    def active_start(self) -> int:
        """The iteration after which V2G adds its term (``start_iteration``, else the host's, else the default)."""
        if self.start_iteration is not None:
            return self.start_iteration
        if self.host_start_iteration is not None:
            return self.host_start_iteration
        return self.default_start_iteration

    def loss(
        self,
        base_loss: torch.Tensor,
        render_depth: RenderDepthFn | None = None,
        *,
        iteration: int | None = None,
    ) -> torch.Tensor:
        """The V2G term to add to the host's loss just before its ``backward()``.

        Args:
            base_loss: the host's scalar loss of this step (its value sets the 0.9 cap; detached here).
            render_depth: depth source for this step; default :attr:`render_depth`.
            iteration: the host's iteration number; default the previous one plus one. Up to
                :attr:`active_start` the term is a zero and no hook is called.

        Returns:
            A scalar tensor (a zero when no hook contributes or before the start).

        Raises:
            ConfigError: no depth source given or known (from the start on).
        """
        if not isinstance(base_loss, torch.Tensor):
            base_loss = torch.as_tensor(float(base_loss))
        term = self.step_term(base_loss, render_depth, iteration=iteration, require_depth=True)
        return term if term is not None else torch.zeros((), dtype=base_loss.dtype, device=base_loss.device)

    def step_term(
        self,
        base_loss: torch.Tensor,
        render_depth: RenderDepthFn | None = None,
        *,
        iteration: int | None = None,
        require_depth: bool = False,
    ) -> torch.Tensor | None:
        """One host step: counts it, runs the no-op watch and returns the V2G term (None before the start or, unless
        ``require_depth``, without a depth source)."""
        self.iteration = int(iteration) if iteration is not None else self.iteration + 1
        self.steps_seen += 1
        render = render_depth if render_depth is not None else self.render_depth
        total = None
        if self.iteration > self.active_start:
            if render is None and require_depth:
                raise ConfigError(
                    f"{type(self).__name__}.loss: no depth source; pass render_depth=fn(cameras, "
                    "requires_grad) or set adapter.render_depth (install() sets it from the host's "
                    "render calls)."
                )
            if render is not None:
                total = self._hook_terms(base_loss, render)
        self._watch()
        return total

    def _hook_terms(self, base_loss: torch.Tensor, render: RenderDepthFn) -> torch.Tensor:
        before = self.regularizer.valid_updates if self.regularizer is not None else None
        results = self.plugin_manager.hook.v2g_before_backward(
            base_loss=base_loss.detach(), render_depth=render
        )
        total = torch.zeros((), dtype=base_loss.dtype, device=base_loss.device)
        grad = False
        for term in results:
            if term is not None:
                total = total + term.to(device=base_loss.device)
                grad = grad or bool(term.requires_grad)
        updated = (
            self.regularizer.valid_updates > before
            if self.regularizer is not None and before is not None
            else grad
        )
        self.updates += int(bool(updated))
        return total

    def _watch(self) -> None:
        """The no-op warnings: a reset without a clip, and no V2G update after the host's pseudo-view start."""
        it = self.iteration
        if (
            self._awaiting_clip_since is not None
            and it - self._awaiting_clip_since >= self.no_clip_warn_steps
        ):
            self.warn_once(
                "no-clip",
                f"{it - self._awaiting_clip_since} training steps ago (iteration "
                f"{self._awaiting_clip_since}) the host dropped its pseudo-views or prepared a new "
                f"trajectory ({self.reset_point}), and no restored clip has reached V2G since: "
                f"{self.capture_point} was not called. A restoration mode whose class overrides the "
                f"capture method without being wrapped, or a fork that moved it, does this; pass "
                f"{self.capture_hint} to install() (`v2g check-host {self.host} <checkout>` lists the "
                "points it finds).",
            )
        start = self.active_start
        if self.updates == 0 and it - start >= self.no_update_warn_steps:
            if self.clips_captured == 0:
                why = (
                    f"no restored clip has reached V2G ({self.capture_point} was never called; pass "
                    f"{self.capture_hint} to install())"
                )
            elif self.render_depth is None:
                why = (
                    "no depth source: the host's render() was never seen (pass render_name= to install(), or "
                    "call adapter.remember(render, gaussians, pipe, background) in a manual patch)"
                )
            else:
                why = (
                    f"{self.clips_captured} clips were captured but every V2G step was skipped (see the "
                    "regularizer's step info 'reason': e.g. no valid pixels, zero-baseline pairs)"
                )
            self.warn_once(
                "no-update",
                f"V2G has not updated once in the {it - start} steps since the host's "
                f"pseudo-view phase began (after iteration {start}): {why}.",
            )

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
        if self.installed and self.clips_captured and self.steps_seen == 0:
            self.warn_once(
                "no-loss",
                f"{self.clips_captured} clips were captured but the loss hook never ran (no "
                "scalar loss.backward() inside the wrapped training function).",
            )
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
        if (
            getattr(gaussians, "optimizer_type", None) == "sparse_adam"
            or type(optimizer).__name__ == "SparseGaussianAdam"
        ):
            self.warn_once("sparse-adam", SPARSE_ADAM_MESSAGE)
