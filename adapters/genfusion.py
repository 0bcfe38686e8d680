"""GenFusion adapter (``Inception3D/GenFusion``, ``Reconstruction/``; 2DGS renderer), the GenFusion-family installer.

Host loop (``docs/integration/genfusion.md``): ``TrainManager.run_with_repair`` alternates ``train(start, end)`` with
``scene.regset.clear()`` and ``Outpaint{Crop,Sparse,Rotation}(...).run(i)``; each restored 16-frame clip goes through
``add_trainset(novel_views, repaired_rgb [3, T, H, W], repaired_depth, start_add_index)`` into the shuffled
``RegSet``; each training iteration ends with one ``total_loss.backward()``. ``OutpaintRotation`` overrides
``add_trainset`` (its own copy), so the capture wraps ``OutpaintBase.add_trainset`` **and** every subclass that
defines its own (found through ``__subclasses__`` when ``install`` runs, or passed as ``outpaint_classes``); a call
that reaches a wrapped method from inside another (``super().add_trainset``) is captured once.

What the adapter does:
    - capture: after ``add_trainset``, the whole clip (all T frames, overlap included) in frame order with its
      ``CameraInfo`` cameras (``K`` already crop-shifted, at the frames' size) -> ``v2g_clip_restored``;
    - start: V2G adds its term after ``args.start_diffusion_iter`` (the host's pseudo-view start, read from the
      ``TrainManager``; 1000 by default), counting iterations from ``train(start_iter, end_iter)``;
    - reset: after ``RegSet.clear()`` -> ``v2g_pseudo_views_reset``;
    - loss: while ``TrainManager.train`` runs, the host's ``total_loss.backward()`` back-propagates
      ``total_loss + V2G`` (base loss for the cap: ``total_loss``);
    - depth: the host's own ``render()`` at the pair's cameras, ``surf_depth`` (alpha-normalised z with the default
      ``depth_ratio=0``) and ``rend_alpha``. The Gaussians, ``pipe`` and background are read from the host's latest
      ``render(viewpoint_camera, pc, pipe, bg_color, ...)`` call.
"""

from __future__ import annotations

from typing import Any

import pluggy
import torch

from v2g import V2GRegularizer
from v2g.errors import ConfigError, ShapeError
from v2g.hookspecs import hookimpl

from .conventions import cameras_from_camera_info
from .render_host import CameraFactory, RenderHostAdapter

__all__ = ["GenFusionAdapter", "capture_classes", "install"]


def capture_classes(outpaint_base: Any, extra: Any = (), *, method: str = "add_trainset") -> list[Any]:
    """``outpaint_base`` and every (transitive) subclass that defines its own ``method``, plus ``extra``.

    Subclasses are those imported when this runs (the host's ``train`` module imports all its outpainters).
    """
    found: list[Any] = [outpaint_base]
    stack: list[Any] = list(type.__subclasses__(outpaint_base)) if isinstance(outpaint_base, type) else []
    while stack:
        klass = stack.pop(0)
        if method in vars(klass) and klass not in found:
            found.append(klass)
        stack.extend(type.__subclasses__(klass))
    for klass in extra:
        if klass not in found:
            found.append(klass)
    return found


class GenFusionAdapter(RenderHostAdapter):
    """V2G for GenFusion-style loops (see the module docstring; arguments as
    :class:`~v2g.adapters.render_host.RenderHostAdapter`)."""

    host = "genfusion"
    default_start_iteration = 1000  # args.py --start_diffusion_iter
    capture_point = "OutpaintBase.add_trainset"
    reset_point = "RegSet.clear"
    capture_hint = "outpaint_classes=[...] (each class with its own add_trainset)"

    def iteration_base(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> int | None:
        """``TrainManager.train(self, start_iter, end_iter)`` runs iterations ``start_iter + 1 .. end_iter``."""
        start: Any = kwargs.get("start_iter", args[1] if len(args) > 1 else None)
        return int(start) if isinstance(start, (int, float)) or hasattr(start, "__index__") else None

    def host_start(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> int | None:
        """``self.args.start_diffusion_iter`` of the ``TrainManager`` (the pseudo-view term runs after it)."""
        value = getattr(getattr(args[0], "args", None), "start_diffusion_iter", None) if args else None
        return int(value) if isinstance(value, (int, float)) else None

    # -- capture -------------------------------------------------------------------------------------------------
    def frames_from_host(self, repaired_rgb: Any) -> torch.Tensor:
        """GenFusion's ``repaired_rgb`` [3, T, H, W] in [0, 1] -> (T, 3, H, W)."""
        fn = f"{type(self).__name__}.capture"
        if not isinstance(repaired_rgb, torch.Tensor) or repaired_rgb.ndim != 4 or repaired_rgb.shape[0] != 3:
            shape = (
                tuple(repaired_rgb.shape) if isinstance(repaired_rgb, torch.Tensor) else type(repaired_rgb)
            )
            raise ShapeError(
                f"{fn}: expected GenFusion's repaired_rgb of shape (3, T, H, W), got {shape}.",
                expected="(3, T, H, W)",
                actual=shape,
            )
        return repaired_rgb.permute(1, 0, 2, 3)

    def capture(self, novel_views: Any, repaired_rgb: Any, **meta: Any) -> list[str]:
        """One restored clip as ``add_trainset`` receives it: ``CameraInfo`` list and the host's frame tensor."""
        frames = self.frames_from_host(repaired_rgb)
        views = list(novel_views)
        if len(views) != frames.shape[0]:
            raise ShapeError(
                f"{type(self).__name__}.capture: {frames.shape[0]} frames but {len(views)} cameras.",
                expected=frames.shape[0],
                actual=len(views),
            )
        cameras = cameras_from_camera_info(views, size=(frames.shape[-2], frames.shape[-1]))
        return self.clip_restored(frames, cameras, **meta)

    # -- install -----------------------------------------------------------------------------------------------------
    def _capture_wrapper(self, original: Any) -> Any:
        """``add_trainset`` that captures after the host's code ran, once per outermost call."""

        def run(outpaint: Any, novel_views: Any, repaired_rgb: Any, *args: Any, **kwargs: Any) -> Any:
            self._capture_depth += 1
            try:
                result = original(outpaint, novel_views, repaired_rgb, *args, **kwargs)
            finally:
                self._capture_depth -= 1
            if self._capture_depth == 0:
                self.capture(novel_views, repaired_rgb)
            return result

        return run

    def install(
        self,
        *,
        train_module: Any,
        outpaint_base: Any,
        regset: Any,
        trainer: str = "TrainManager",
        train_method: str = "train",
        render_name: str = "render",
        outpaint_classes: Any = (),
        capture_method: str = "add_trainset",
    ) -> GenFusionAdapter:
        """Wraps the host at run time; :meth:`uninstall` restores it exactly.

        Args:
            train_module: the host's ``train`` module (holds ``TrainManager`` and the imported ``render``).
            outpaint_base: the class whose ``add_trainset`` receives each restored clip (``OutpaintBase``); its
                subclasses that define their own ``add_trainset`` (GenFusion's ``OutpaintRotation``) are wrapped too.
            regset: the pseudo-view store class whose ``clear()`` drops the pseudo-views (``RegSet``).
            trainer, train_method, render_name: names inside ``train_module``.
            outpaint_classes: further classes with their own ``add_trainset`` (e.g. defined in a module imported
                after ``install``).
            capture_method: the capture method's name.

        Returns:
            self. :attr:`capture_classes` lists the classes whose method was wrapped.
        """
        trainer_cls = getattr(train_module, trainer, None)
        if trainer_cls is None:
            raise ConfigError(
                f"{type(self).__name__}.install: train_module has no {trainer!r}; pass trainer=."
            )
        inst = self._begin_install()
        self._capture_depth = 0
        self.capture_classes = capture_classes(outpaint_base, outpaint_classes, method=capture_method)
        self.capture_point = " / ".join(f"{k.__name__}.{capture_method}" for k in self.capture_classes)
        self.reset_point = f"{getattr(regset, '__name__', regset)}.clear"
        inst.wrap(train_module, render_name, self._spy_render)
        for klass in self.capture_classes:
            inst.wrap(klass, capture_method, self._capture_wrapper)
        inst.wrap(regset, "clear", lambda orig: self._after(orig, lambda *a, **k: self.pseudo_views_reset()))
        inst.wrap(trainer_cls, train_method, self._scoped)
        return self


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
) -> GenFusionAdapter:
    """Adds V2G to a GenFusion run without editing its code; returns the adapter (``adapter.uninstall()`` undoes it).

    ``start_iteration`` (default: the host's ``args.start_diffusion_iter``) and the warning thresholds are those of
    :class:`~v2g.adapters.base.HostAdapter`; ``**names`` go to :meth:`GenFusionAdapter.install` (``trainer``,
    ``train_method``, ``render_name``, ``outpaint_classes``, ``capture_method``).

    Example (from ``Reconstruction/``; ``python -m v2g.adapters.launch genfusion -- <args>`` does the same):
        >>> import train, v2g                                                  # doctest: +SKIP
        >>> from args import config_args                                       # doctest: +SKIP
        >>> from extrapolation.outpaint.base import OutpaintBase               # doctest: +SKIP
        >>> from datasets.regset import RegSet                                 # doctest: +SKIP
        >>> from v2g.adapters import genfusion                                 # doctest: +SKIP
        >>> adapter = genfusion.install(v2g.V2GRegularizer(), train_module=train, outpaint_base=OutpaintBase,
        ...                             regset=RegSet)                         # doctest: +SKIP
        >>> train.TrainManager(config_args()).run()                            # doctest: +SKIP
    """
    adapter = GenFusionAdapter(
        regularizer,
        plugin_manager=plugin_manager,
        drift_guard=drift_guard,
        camera_factory=camera_factory,
        start_iteration=start_iteration,
        no_clip_warn_steps=no_clip_warn_steps,
        no_update_warn_steps=no_update_warn_steps,
    )
    return adapter.install(train_module=train_module, outpaint_base=outpaint_base, regset=regset, **names)


@hookimpl
def v2g_adapter_info() -> dict[str, str]:
    """Entry-point discovery (group ``v2g``): what this adapter covers and where its guide is."""
    return {
        "name": "genfusion",
        "host": "GenFusion (2DGS renderer)",
        "install": "v2g.adapters.genfusion:install",
        "docs": "docs/integration/genfusion.md",
    }
