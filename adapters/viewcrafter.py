"""ViewCrafter-style adapter: 25-frame clips whose frame 0 is a training view (``docs/integration/viewcrafter.md``).

Two sources of ViewCrafter clips are supported:
    - the public ViewCrafter <-> 3DGS loop ``guidedvd-3dgs`` (``train_guidedvd.py::training``): every 260 iterations
      ``ViewCrafterWrapper.preprocess_video_diffusion(which_train_view, traj)`` returns the trajectory's
      ``camera_traj_c2ws`` [25, 4, 4] (OpenCV c2w, 3DGS world) and ``run_video_diffusion(...)`` the restored clip
      [25, 3, h, w] in [0, 1]; the host then rebuilds its ``pseudo_stack`` (frames 1..24, upsampled to training size,
      centred-K ``PseudoCamera``). Its confidence rasterizer returns accumulated ``depth = sum w z`` and ``alpha``.
      ``install`` wraps the two wrapper methods (capture; a new restoration resets the store), the module's
      ``render`` (context) and ``training`` (loss before its single ``loss.backward()``).
    - official ViewCrafter's ``nvs_sparse_view_interp`` output (no 3DGS code was released):
      :meth:`ViewCrafterAdapter.capture_pytorch3d` splits the concatenated ``(N - 1) * 25`` frames (HWC, [-1, 1]) into
      clips, frame k of clip c at pose ``c * 24 + k`` of the PyTorch3D cameras, with K rescaled from DUSt3R's
      288 x 512 to the 576 x 1024 frames.
"""

from __future__ import annotations

from v2g.hookspecs import hookimpl

from collections.abc import Callable, Sequence
from typing import Any

import pluggy
import torch

from v2g import Cameras, V2GRegularizer
from v2g.errors import ConfigError, ShapeError

from .conventions import K_from_fov, cameras_from_graphdeco, cameras_from_pytorch3d
from .depth import accumulated_depth
from .render_host import CameraFactory, RenderHostAdapter

__all__ = ["ViewCrafterAdapter", "install", "viewcrafter_clips"]

CLIP_LENGTH = 25


def viewcrafter_clips(frames: torch.Tensor, cameras: Cameras, clip_length: int = CLIP_LENGTH
                      ) -> list[tuple[torch.Tensor, Cameras]]:
    """Splits ViewCrafter's concatenated clips: frame k of clip c belongs to pose ``c (L - 1) + k``.

    Args:
        frames: ((N - 1) L, 3, H, W) the clips one after the other (boundary frames duplicated).
        cameras: (N - 1)(L - 1) + 1 cameras of the interpolated trajectory.
        clip_length: L (25).

    Returns:
        One (frames (L, 3, H, W), cameras (L)) per clip.
    """
    fn = "viewcrafter_clips"
    if frames.ndim != 4 or frames.shape[0] % clip_length:
        raise ShapeError(f"{fn}: expected frames (C*{clip_length}, 3, H, W), got {tuple(frames.shape)}.",
                         actual=tuple(frames.shape))
    count = frames.shape[0] // clip_length
    if len(cameras) != count * (clip_length - 1) + 1:
        raise ShapeError(f"{fn}: {count} clips of {clip_length} frames need {count * (clip_length - 1) + 1} poses, "
                         f"got {len(cameras)}.", expected=count * (clip_length - 1) + 1, actual=len(cameras))
    clips = []
    for c in range(count):
        start = c * (clip_length - 1)
        clips.append((frames[c * clip_length:(c + 1) * clip_length], cameras[list(range(start, start + clip_length))]))
    return clips


def _first_matching(fn: str, result: Any, ndim: int, tail: tuple[int, ...], what: str) -> torch.Tensor:
    """The unique tensor of ``result`` (a tensor or a tuple/list) with ``ndim`` axes ending in ``tail``."""
    items = result if isinstance(result, (tuple, list)) else [result]
    found = [x for x in items if isinstance(x, torch.Tensor) and x.ndim == ndim
             and tuple(x.shape[ndim - len(tail):]) == tail]
    if len(found) != 1:
        raise ConfigError(f"{fn}: cannot tell the {what} in the host's return value ({len(found)} candidates); pass "
                          f"the extractor argument of install().", actual=len(found))
    return found[0]


def _default_c2ws(result: Any) -> torch.Tensor:
    return _first_matching("ViewCrafterAdapter", result, 3, (4, 4), "camera_traj_c2ws (T, 4, 4)")


def _default_frames(result: Any) -> torch.Tensor:
    items = result if isinstance(result, (tuple, list)) else [result]
    found = [x for x in items if isinstance(x, torch.Tensor) and x.ndim == 4]
    if len(found) != 1:
        raise ConfigError("ViewCrafterAdapter: cannot tell the restored frames in run_video_diffusion's return "
                          "value; pass frames_from= to install().")
    return found[0]


def _default_intrinsics(which_train_view: Any, *args: Any, **kwargs: Any) -> tuple[torch.Tensor, int, int]:
    """K (centred, from FoV) and size of a graphdeco-style training camera (guidedvd's PseudoCamera convention)."""
    fields = ("FoVx", "FoVy", "image_height", "image_width")
    if not all(hasattr(which_train_view, f) for f in fields):
        raise ConfigError("ViewCrafterAdapter: the first argument of preprocess_video_diffusion is not a camera "
                          f"with {fields}; pass intrinsics=fn(*args) -> (K (3, 3), H, W) to install().")
    h, w = int(which_train_view.image_height), int(which_train_view.image_width)
    return K_from_fov(which_train_view.FoVx, which_train_view.FoVy, h, w), h, w


class ViewCrafterAdapter(RenderHostAdapter):
    """V2G for ViewCrafter-style loops (see the module docstring).

    Args:
        regularizer, plugin_manager, drift_guard, camera_factory, render_kwargs: as
            :class:`~v2g.adapters.render_host.RenderHostAdapter`.
        depth_key, alpha_key: keys of the accumulated depth and alpha in the host's render output.
    """

    host = "viewcrafter"

    def __init__(self, regularizer: V2GRegularizer | None = None, *,
                 plugin_manager: pluggy.PluginManager | None = None, drift_guard: Any = None,
                 camera_factory: CameraFactory | None = None, render_kwargs: dict[str, Any] | None = None,
                 depth_key: str = "depth", alpha_key: str = "alpha") -> None:
        super().__init__(regularizer, plugin_manager=plugin_manager, drift_guard=drift_guard,
                         camera_factory=camera_factory, render_kwargs=render_kwargs)
        self.depth_key, self.alpha_key = depth_key, alpha_key
        self._trajectory: tuple[torch.Tensor, torch.Tensor, int, int] | None = None

    # -- capture -------------------------------------------------------------------------------------------------
    def capture_video(self, frames: torch.Tensor, c2ws: torch.Tensor, K: torch.Tensor, size: tuple[int, int],
                      **meta: Any) -> list[str]:
        """One clip from guidedvd's wrapper: frames (T, 3, h, w) in [0, 1], OpenCV ``c2ws`` (T, 4, 4), K at ``size``.

        Frame 0 is the training view the trajectory starts from (``clip_meta[id]["train_view_frame"] == 0``); K is
        rescaled from ``size`` (the training resolution) to the frames' h x w.
        """
        fn = f"{type(self).__name__}.capture_video"
        if frames.ndim != 4 or frames.shape[1] != 3:
            raise ShapeError(f"{fn}: expected frames of shape (T, 3, h, w), got {tuple(frames.shape)}.",
                             actual=tuple(frames.shape))
        count = frames.shape[0]
        c2ws = c2ws.detach().to("cpu", torch.float64)
        if tuple(c2ws.shape) != (count, 4, 4):
            raise ShapeError(f"{fn}: expected c2ws of shape ({count}, 4, 4) for {count} frames, got "
                             f"{tuple(c2ws.shape)}.", expected=(count, 4, 4), actual=tuple(c2ws.shape))
        K = torch.as_tensor(K).detach().to("cpu", torch.float64).expand(count, 3, 3)
        cameras = Cameras.from_c2w(K.clone(), c2ws, int(size[0]), int(size[1]))
        cameras = cameras.resize(frames.shape[-2], frames.shape[-1])
        meta.setdefault("train_view_frame", 0)
        return self.clip_restored(frames, cameras, **meta)

    def capture_pytorch3d(self, frames: torch.Tensor, cameras: Any, *, clip_length: int = CLIP_LENGTH,
                          value_range: tuple[float, float] = (-1.0, 1.0)) -> list[str]:
        """Official ViewCrafter output: frames ((N-1) L, H, W, 3) in ``value_range`` and PyTorch3D cameras."""
        fn = f"{type(self).__name__}.capture_pytorch3d"
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ShapeError(f"{fn}: expected frames of shape (T, H, W, 3) (ViewCrafter's HWC), got "
                             f"{tuple(frames.shape)}.", actual=tuple(frames.shape))
        low, high = value_range
        chw = ((frames.permute(0, 3, 1, 2).float() - low) / (high - low))
        cams = cameras_from_pytorch3d(cameras, size=(chw.shape[-2], chw.shape[-1]))
        ids = []
        for clip_frames, clip_cams in viewcrafter_clips(chw, cams, clip_length):
            ids += self.clip_restored(clip_frames, clip_cams, train_view_frame=0)
        return ids

    def capture_pseudo_stack(self, pseudo_stack: Sequence[Any], *, image_attr: str = "pseudo_gt") -> list[str]:
        """guidedvd's rebuilt ``pseudo_stack`` (frames 1..24 in order, graphdeco cameras with ``pseudo_gt``)."""
        views = list(pseudo_stack)
        if not views:
            raise ConfigError(f"{type(self).__name__}.capture_pseudo_stack: the pseudo stack is empty.")
        frames = torch.stack([getattr(v, image_attr).detach() for v in views])
        cameras = cameras_from_graphdeco(views, size=(frames.shape[-2], frames.shape[-1]))
        return self.clip_restored(frames, cameras)

    # -- depth -----------------------------------------------------------------------------------------------------
    def _render_one(self, render: Callable[..., Any], gaussians: Any, pipe: Any, background: Any,
                    cameras: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
        pkg = render(self.camera_factory(cameras), gaussians, pipe, background, **self.render_kwargs)
        for key in (self.depth_key, self.alpha_key):
            if not isinstance(pkg, dict) or key not in pkg:
                raise ConfigError(f"{type(self).__name__}: the host's render output has no {key!r}; pass "
                                  "depth_key/alpha_key.", expected=key)
        return accumulated_depth(pkg[self.depth_key], pkg[self.alpha_key])

    # -- install -----------------------------------------------------------------------------------------------------
    def install_guidedvd(self, *, train_module: Any, wrapper_cls: Any, training: str = "training",
                         render_name: str = "render",
                         intrinsics: Callable[..., tuple[torch.Tensor, int, int]] = _default_intrinsics,
                         c2ws_from: Callable[[Any], torch.Tensor] = _default_c2ws,
                         frames_from: Callable[[Any], torch.Tensor] = _default_frames) -> ViewCrafterAdapter:
        """Wraps a guidedvd-style host at run time; :meth:`uninstall` restores it exactly.

        Args:
            train_module: the host's training module (``train_guidedvd``), holding ``training`` and ``render``.
            wrapper_cls: ``ViewCrafterWrapper``, whose ``preprocess_video_diffusion`` and ``run_video_diffusion``
                are wrapped.
            intrinsics: ``fn(*preprocess_args) -> (K (3, 3), H, W)`` of the trajectory at training resolution;
                default from the FoV of the training camera passed first (centred principal point).
            c2ws_from: picks ``camera_traj_c2ws`` out of ``preprocess_video_diffusion``'s return value.
            frames_from: picks the (T, 3, h, w) clip out of ``run_video_diffusion``'s return value.
        """
        inst = self._begin_install()

        def on_preprocess(original: Callable[..., Any]) -> Callable[..., Any]:
            def run(wrapper: Any, *args: Any, **kwargs: Any) -> Any:
                result = original(wrapper, *args, **kwargs)
                self.pseudo_views_reset()  # guidedvd replaces its pseudo stack with every new trajectory
                K, h, w = intrinsics(*args, **kwargs)
                self._trajectory = (c2ws_from(result), torch.as_tensor(K), int(h), int(w))
                return result
            return run

        def on_diffusion(original: Callable[..., Any]) -> Callable[..., Any]:
            def run(wrapper: Any, *args: Any, **kwargs: Any) -> Any:
                result = original(wrapper, *args, **kwargs)
                if self._trajectory is None:
                    raise ConfigError("ViewCrafterAdapter: run_video_diffusion ran before preprocess_video_diffusion; "
                                      "the clip's cameras are unknown.")
                c2ws, K, h, w = self._trajectory
                self.capture_video(frames_from(result), c2ws, K, (h, w))
                return result
            return run

        inst.wrap(train_module, render_name, self._spy_render)
        inst.wrap(wrapper_cls, "preprocess_video_diffusion", on_preprocess)
        inst.wrap(wrapper_cls, "run_video_diffusion", on_diffusion)
        inst.wrap(train_module, training, self._scoped)
        return self


def install(regularizer: V2GRegularizer | None = None, *, train_module: Any, wrapper_cls: Any,
            plugin_manager: pluggy.PluginManager | None = None, drift_guard: Any = None,
            camera_factory: CameraFactory | None = None, **options: Any) -> ViewCrafterAdapter:
    """Adds V2G to a guidedvd-style ViewCrafter loop without editing its code; returns the adapter.

    Example:
        >>> import train_guidedvd, v2g                                          # doctest: +SKIP
        >>> from utils.viewcrafter_wrapper import ViewCrafterWrapper            # doctest: +SKIP
        >>> from v2g.adapters import viewcrafter                                # doctest: +SKIP
        >>> adapter = viewcrafter.install(v2g.V2GRegularizer(), train_module=train_guidedvd,
        ...                               wrapper_cls=ViewCrafterWrapper)       # doctest: +SKIP
        >>> train_guidedvd.training(...)                                        # doctest: +SKIP
    """
    adapter = ViewCrafterAdapter(regularizer, plugin_manager=plugin_manager, drift_guard=drift_guard,
                                 camera_factory=camera_factory)
    return adapter.install_guidedvd(train_module=train_module, wrapper_cls=wrapper_cls, **options)


@hookimpl
def v2g_adapter_info() -> dict[str, str]:
    """Entry-point discovery (group ``v2g``): what this adapter covers and where its guide is."""
    return {"name": "viewcrafter", "host": "ViewCrafter-style loops (guidedvd-3dgs, official ViewCrafter output)", "install": "v2g.adapters.viewcrafter:install",
            "docs": "docs/integration/viewcrafter.md"}
