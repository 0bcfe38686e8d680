"""ViewCrafter-style adapter: 25-frame clips whose frame 0 is a training view (``docs/integration/viewcrafter.md``).

Two sources of ViewCrafter clips are supported:
    - the public ViewCrafter <-> 3DGS loop ``guidedvd-3dgs`` (``train_guidedvd.py::training``): every 260 iterations
      ``ViewCrafterWrapper.preprocess_video_diffusion(which_train_view, defined_camera_traj_c2ws, ...)`` (an **int**
      index into the wrapper's ``train_cams``) returns ``(pc_render_results, camera_traj_c2ws [25, 4, 4])`` (OpenCV
      c2w, 3DGS world; the host turns it into numpy next) and ``run_video_diffusion(...)`` the restored clip
      [25, 3, h, w] in [0, 1] at the video model's size; the host resizes it to the training size and rebuilds its
      ``pseudo_stack`` (frames 1..24) with ``PseudoCamera`` s (centred principal point, the training view's FoV).
      Its confidence rasterizer returns accumulated ``depth = sum w z`` and ``alpha``. ``install`` wraps the two
      wrapper methods, the module's ``render`` (context) and ``training`` (loss before its single
      ``loss.backward()``, from the host's ``args.start_sample_pseudo`` on). The clip is captured the way the host
      builds its pseudo-views: frames resized (bilinear, ``align_corners=False``) to the training size, K centred
      with the training camera's FoV; the store is reset only once the new clip has been extracted.
    - official ViewCrafter's ``nvs_sparse_view_interp`` output (no 3DGS code was released):
      :meth:`ViewCrafterAdapter.capture_pytorch3d` splits the concatenated ``(N - 1) * 25`` frames (HWC, [-1, 1]) into
      clips, frame k of clip c at pose ``c * 24 + k`` of the PyTorch3D cameras, with K rescaled from DUSt3R's
      288 x 512 to the 576 x 1024 frames.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pluggy
import torch
import torch.nn.functional as F

from v2g import Cameras, V2GRegularizer
from v2g.errors import ConfigError, ShapeError
from v2g.hookspecs import hookimpl

from .conventions import K_from_fov, cameras_from_graphdeco, cameras_from_pytorch3d
from .depth import accumulated_depth
from .render_host import CameraFactory, RenderHostAdapter

__all__ = ["ViewCrafterAdapter", "install", "viewcrafter_clips"]

CLIP_LENGTH = 25


def viewcrafter_clips(
    frames: torch.Tensor, cameras: Cameras, clip_length: int = CLIP_LENGTH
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
        raise ShapeError(
            f"{fn}: expected frames (C*{clip_length}, 3, H, W), got {tuple(frames.shape)}.",
            actual=tuple(frames.shape),
        )
    count = frames.shape[0] // clip_length
    if len(cameras) != count * (clip_length - 1) + 1:
        raise ShapeError(
            f"{fn}: {count} clips of {clip_length} frames need {count * (clip_length - 1) + 1} poses, "
            f"got {len(cameras)}.",
            expected=count * (clip_length - 1) + 1,
            actual=len(cameras),
        )
    clips = []
    for c in range(count):
        start = c * (clip_length - 1)
        clips.append(
            (
                frames[c * clip_length : (c + 1) * clip_length],
                cameras[list(range(start, start + clip_length))],
            )
        )
    return clips


def _first_matching(fn: str, result: Any, ndim: int, tail: tuple[int, ...], what: str) -> torch.Tensor:
    """The unique tensor or numpy array of ``result`` (one, or a tuple/list) with ``ndim`` axes ending in ``tail``."""
    items = result if isinstance(result, (tuple, list)) else [result]
    found = [
        torch.as_tensor(x) if isinstance(x, np.ndarray) else x
        for x in items
        if isinstance(x, (torch.Tensor, np.ndarray))
        and x.ndim == ndim
        and tuple(x.shape[ndim - len(tail) :]) == tail
    ]
    if len(found) != 1:
        raise ConfigError(
            f"{fn}: cannot tell the {what} in the host's return value ({len(found)} candidates); pass "
            f"the extractor argument of install().",
            actual=len(found),
        )
    return found[0]


def _default_c2ws(result: Any) -> torch.Tensor:
    return _first_matching("ViewCrafterAdapter", result, 3, (4, 4), "camera_traj_c2ws (T, 4, 4)")


def _default_frames(result: Any) -> torch.Tensor:
    items = result if isinstance(result, (tuple, list)) else [result]
    found = [x for x in items if isinstance(x, torch.Tensor) and x.ndim == 4]
    if len(found) != 1:
        raise ConfigError(
            "ViewCrafterAdapter: cannot tell the restored frames in run_video_diffusion's return "
            "value; pass frames_from= to install()."
        )
    return found[0]


_FOV_SIZE_FIELDS = (
    ("FoVx", "FoVy", "image_height", "image_width"),  # graphdeco Camera / PseudoCamera
    ("FovX", "FovY", "height", "width"),
)  # graphdeco CameraInfo (the wrapper's train_cams)


def _fov_size(camera: Any) -> tuple[float, float, int, int] | None:
    for fields in _FOV_SIZE_FIELDS:
        if all(hasattr(camera, f) for f in fields):
            fx, fy, h, w = (getattr(camera, f) for f in fields)
            return float(fx), float(fy), int(h), int(w)
    return None


def _default_intrinsics(wrapper: Any, *args: Any, **kwargs: Any) -> tuple[torch.Tensor, int, int]:
    """K and size of the trajectory's training view, as guidedvd builds its ``PseudoCamera`` s.

    ``which_train_view`` (first argument or keyword of ``preprocess_video_diffusion``) is guidedvd's int index into
    ``wrapper.train_cams`` (``CameraInfo`` with ``FovX``, ``FovY``, ``width``, ``height``), or a camera object
    itself. K has a centred principal point (``getProjectionMatrix``) and the view's FoV at the training size.
    """
    which = kwargs.get("which_train_view", args[0] if args else None)
    fn = "ViewCrafterAdapter"
    camera = which
    if _fov_size(which) is None:
        if isinstance(which, torch.Tensor) and which.numel() == 1:
            which = which.item()
        if not isinstance(which, (int, np.integer)):
            raise ConfigError(
                f"{fn}: preprocess_video_diffusion's which_train_view is neither a training-view index "
                f"nor a camera (got {type(which).__name__}); pass intrinsics=fn(wrapper, *args, "
                "**kwargs) -> (K (3, 3), H, W) to install().",
                actual=type(which).__name__,
            )
        cams = getattr(wrapper, "train_cams", None)
        if cams is None or not 0 <= int(which) < len(cams):
            raise ConfigError(
                f"{fn}: the wrapper has no train_cams[{int(which)}] to take the training view's FoV "
                "and size from; pass intrinsics=fn(wrapper, *args, **kwargs) -> (K (3, 3), H, W) to "
                "install().",
                actual=int(which),
            )
        camera = cams[int(which)]
    fields = _fov_size(camera)
    if fields is None:
        raise ConfigError(
            f"{fn}: the training view {type(camera).__name__} has neither (FoVx, FoVy, image_height, "
            "image_width) nor (FovX, FovY, height, width); pass intrinsics=fn(wrapper, *args, **kwargs)"
            " -> (K (3, 3), H, W) to install()."
        )
    fov_x, fov_y, h, w = fields
    return K_from_fov(fov_x, fov_y, h, w), h, w


class ViewCrafterAdapter(RenderHostAdapter):
    """V2G for ViewCrafter-style loops (see the module docstring).

    Args:
        regularizer, plugin_manager, drift_guard, camera_factory, render_kwargs: as
            :class:`~v2g.adapters.render_host.RenderHostAdapter`.
        depth_key, alpha_key: keys of the accumulated depth and alpha in the host's render output.
        **watch: ``start_iteration`` (default the host's ``args.start_sample_pseudo``, 2000), ``no_clip_warn_steps``,
            ``no_update_warn_steps`` (:class:`~v2g.adapters.base.HostAdapter`).
    """

    def iteration_base(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> int | None:
        """guidedvd's ``training`` runs iterations 1, 2, ... (no checkpoint resume)."""
        return 0

    def host_start(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> int | None:
        """``start_sample_pseudo`` of the first argument of ``training(dataset, opt, pipe, args)`` that has one."""
        for value in (*args, *kwargs.values()):
            start = getattr(value, "start_sample_pseudo", None)
            if isinstance(start, (int, float)) and not isinstance(start, bool):
                return int(start)
        return None

    host = "viewcrafter"
    default_start_iteration = 2000  # guidedvd arguments/__init__.py start_sample_pseudo
    capture_point = "ViewCrafterWrapper.run_video_diffusion"
    reset_point = "ViewCrafterWrapper.preprocess_video_diffusion"
    capture_hint = "wrapper_cls= (the class whose run_video_diffusion returns the clip) or frames_from="

    def __init__(
        self,
        regularizer: V2GRegularizer | None = None,
        *,
        plugin_manager: pluggy.PluginManager | None = None,
        drift_guard: Any = None,
        camera_factory: CameraFactory | None = None,
        render_kwargs: dict[str, Any] | None = None,
        depth_key: str = "depth",
        alpha_key: str = "alpha",
        **watch: Any,
    ) -> None:
        super().__init__(
            regularizer,
            plugin_manager=plugin_manager,
            drift_guard=drift_guard,
            camera_factory=camera_factory,
            render_kwargs=render_kwargs,
            **watch,
        )
        self.depth_key, self.alpha_key = depth_key, alpha_key
        self._trajectory: tuple[torch.Tensor, torch.Tensor, int, int] | None = None

    # -- capture -------------------------------------------------------------------------------------------------
    def capture_video(
        self,
        frames: torch.Tensor,
        c2ws: Any,
        K: Any,
        size: tuple[int, int],
        *,
        resize: bool = True,
        **meta: Any,
    ) -> list[str]:
        """One clip from guidedvd's wrapper: frames (T, 3, h, w) in [0, 1], OpenCV ``c2ws`` (T, 4, 4), K at ``size``.

        Args:
            frames: the clip at the video model's size (``run_video_diffusion``'s return value).
            c2ws: ``camera_traj_c2ws``, a tensor (any device) or the numpy array the host turns it into.
            K: (3, 3) intrinsics at ``size`` (guidedvd: centred, the training view's FoV).
            size: (H, W) the training size.
            resize: resize the frames to ``size`` as the host does (bilinear, ``align_corners=False``) and announce
                them with K as it is (the host's ``PseudoCamera``); False keeps the video size and rescales K.

        Frame 0 is the training view the trajectory starts from (``clip_meta[id]["train_view_frame"] == 0``).
        """
        fn = f"{type(self).__name__}.capture_video"
        if not isinstance(frames, torch.Tensor) or frames.ndim != 4 or frames.shape[1] != 3:
            shape = tuple(frames.shape) if hasattr(frames, "shape") else type(frames).__name__
            raise ShapeError(f"{fn}: expected frames of shape (T, 3, h, w), got {shape}.", actual=shape)
        count = frames.shape[0]
        size = (int(size[0]), int(size[1]))
        if resize and tuple(frames.shape[-2:]) != size:
            frames = F.interpolate(frames.detach().float(), size=size, mode="bilinear", align_corners=False)
        c2ws = torch.as_tensor(np.asarray(c2ws) if isinstance(c2ws, np.ndarray) else c2ws)
        c2ws = c2ws.detach().to("cpu", torch.float64)
        if tuple(c2ws.shape) != (count, 4, 4):
            raise ShapeError(
                f"{fn}: expected c2ws of shape ({count}, 4, 4) for {count} frames, got {tuple(c2ws.shape)}.",
                expected=(count, 4, 4),
                actual=tuple(c2ws.shape),
            )
        K = torch.as_tensor(K).detach().to("cpu", torch.float64).expand(count, 3, 3)
        cameras = Cameras.from_c2w(K.clone(), c2ws, int(size[0]), int(size[1]))
        cameras = cameras.resize(frames.shape[-2], frames.shape[-1])
        meta.setdefault("train_view_frame", 0)
        return self.clip_restored(frames, cameras, **meta)

    def capture_guidedvd(
        self, diffusion_results: torch.Tensor, camera_traj_c2ws: Any, view: Any, *, resize: bool = True
    ) -> list[str]:
        """guidedvd's manual patch, one call right after ``run_video_diffusion``: reset, then the clip.

        Args:
            diffusion_results: (T, 3, h, w) in [0, 1], the video model's output (before the host resizes it).
            camera_traj_c2ws: (T, 4, 4) OpenCV c2w (the host's numpy array, or the tensor).
            view: the camera whose FoV and size the host gives its ``PseudoCamera`` s (``viewpoint_cam``), or a
                ``CameraInfo`` with ``FovX``, ``FovY``, ``width``, ``height``.
            resize: as :meth:`capture_video`.
        """
        fields = _fov_size(view)
        if fields is None:
            raise ConfigError(
                f"{type(self).__name__}.capture_guidedvd: expected view to be a camera with (FoVx, FoVy, "
                "image_height, image_width) or (FovX, FovY, height, width), got "
                f"{type(view).__name__}.",
                actual=type(view).__name__,
            )
        fov_x, fov_y, h, w = fields
        self.pseudo_views_reset()  # guidedvd replaces its pseudo stack with each new clip
        return self.capture_video(
            diffusion_results, camera_traj_c2ws, K_from_fov(fov_x, fov_y, h, w), (h, w), resize=resize
        )

    def capture_pytorch3d(
        self,
        frames: torch.Tensor,
        cameras: Any,
        *,
        clip_length: int = CLIP_LENGTH,
        value_range: tuple[float, float] = (-1.0, 1.0),
    ) -> list[str]:
        """Official ViewCrafter output: frames ((N-1) L, H, W, 3) in ``value_range`` and PyTorch3D cameras."""
        fn = f"{type(self).__name__}.capture_pytorch3d"
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ShapeError(
                f"{fn}: expected frames of shape (T, H, W, 3) (ViewCrafter's HWC), got "
                f"{tuple(frames.shape)}.",
                actual=tuple(frames.shape),
            )
        low, high = value_range
        chw = (frames.permute(0, 3, 1, 2).float() - low) / (high - low)
        cams = cameras_from_pytorch3d(cameras, size=(chw.shape[-2], chw.shape[-1]))
        ids = []
        for clip_frames, clip_cams in viewcrafter_clips(chw, cams, clip_length):
            ids += self.clip_restored(clip_frames, clip_cams, train_view_frame=0)
        return ids

    def capture_pseudo_stack(
        self, pseudo_stack: Sequence[Any], *, image_attr: str = "pseudo_gt"
    ) -> list[str]:
        """guidedvd's rebuilt ``pseudo_stack`` (frames 1..24 in order, graphdeco cameras with ``pseudo_gt``)."""
        views = list(pseudo_stack)
        if not views:
            raise ConfigError(f"{type(self).__name__}.capture_pseudo_stack: the pseudo stack is empty.")
        frames = torch.stack([getattr(v, image_attr).detach() for v in views])
        cameras = cameras_from_graphdeco(views, size=(frames.shape[-2], frames.shape[-1]))
        return self.clip_restored(frames, cameras)

    # -- depth -----------------------------------------------------------------------------------------------------
    def _render_one(
        self, render: Callable[..., Any], gaussians: Any, pipe: Any, background: Any, cameras: Cameras
    ) -> tuple[torch.Tensor, torch.Tensor]:
        pkg = render(self.camera_factory(cameras), gaussians, pipe, background, **self.render_kwargs)
        for key in (self.depth_key, self.alpha_key):
            if not isinstance(pkg, dict) or key not in pkg:
                raise ConfigError(
                    f"{type(self).__name__}: the host's render output has no {key!r}; pass "
                    "depth_key/alpha_key.",
                    expected=key,
                )
        return accumulated_depth(pkg[self.depth_key], pkg[self.alpha_key])

    # -- install -----------------------------------------------------------------------------------------------------
    def install_guidedvd(
        self,
        *,
        train_module: Any,
        wrapper_cls: Any,
        training: str = "training",
        render_name: str = "render",
        intrinsics: Callable[..., tuple[Any, int, int]] = _default_intrinsics,
        c2ws_from: Callable[[Any], Any] = _default_c2ws,
        frames_from: Callable[[Any], torch.Tensor] = _default_frames,
        resize_to_train: bool = True,
    ) -> ViewCrafterAdapter:
        """Wraps a guidedvd-style host at run time; :meth:`uninstall` restores it exactly.

        Args:
            train_module: the host's training module (``train_guidedvd``), holding ``training`` and ``render``.
            wrapper_cls: ``ViewCrafterWrapper``, whose ``preprocess_video_diffusion`` and ``run_video_diffusion``
                are wrapped.
            intrinsics: ``fn(wrapper, *preprocess_args, **preprocess_kwargs) -> (K (3, 3), H, W)`` of the
                trajectory at training resolution; default the training view ``which_train_view`` (an index into
                ``wrapper.train_cams``, or a camera): its FoV, a centred principal point, its size.
            c2ws_from: picks ``camera_traj_c2ws`` (tensor or numpy) out of ``preprocess_video_diffusion``'s return.
            frames_from: picks the (T, 3, h, w) clip out of ``run_video_diffusion``'s return value.
            resize_to_train: announce the frames resized to the training size (as the host's pseudo-views).
        """
        inst = self._begin_install()

        def on_preprocess(original: Callable[..., Any]) -> Callable[..., Any]:
            def run(wrapper: Any, *args: Any, **kwargs: Any) -> Any:
                result = original(wrapper, *args, **kwargs)
                K, h, w = intrinsics(wrapper, *args, **kwargs)
                self._trajectory = (
                    c2ws_from(result),
                    torch.as_tensor(np.asarray(K) if isinstance(K, np.ndarray) else K),
                    int(h),
                    int(w),
                )
                self.expect_clip()
                return result

            return run

        def on_diffusion(original: Callable[..., Any]) -> Callable[..., Any]:
            def run(wrapper: Any, *args: Any, **kwargs: Any) -> Any:
                result = original(wrapper, *args, **kwargs)
                if self._trajectory is None:
                    raise ConfigError(
                        "ViewCrafterAdapter: run_video_diffusion ran before preprocess_video_diffusion; "
                        "the clip's cameras are unknown."
                    )
                frames = frames_from(result)
                c2ws, K, h, w = self._trajectory
                self._trajectory = None
                self.pseudo_views_reset()  # guidedvd replaces its pseudo stack with each new clip
                self.capture_video(frames, c2ws, K, (h, w), resize=resize_to_train)
                return result

            return run

        inst.wrap(train_module, render_name, self._spy_render)
        inst.wrap(wrapper_cls, "preprocess_video_diffusion", on_preprocess)
        inst.wrap(wrapper_cls, "run_video_diffusion", on_diffusion)
        inst.wrap(train_module, training, self._scoped)
        return self


def install(
    regularizer: V2GRegularizer | None = None,
    *,
    train_module: Any,
    wrapper_cls: Any,
    plugin_manager: pluggy.PluginManager | None = None,
    drift_guard: Any = None,
    camera_factory: CameraFactory | None = None,
    start_iteration: int | None = None,
    no_clip_warn_steps: int = 50,
    no_update_warn_steps: int = 200,
    **options: Any,
) -> ViewCrafterAdapter:
    """Adds V2G to a guidedvd-style ViewCrafter loop without editing its code; returns the adapter.

    V2G starts after the host's ``args.start_sample_pseudo`` unless ``start_iteration`` is given; ``**options`` go
    to :meth:`ViewCrafterAdapter.install_guidedvd` (``training``, ``render_name``, ``intrinsics``, ``c2ws_from``,
    ``frames_from``, ``resize_to_train``).

    Example (from the guidedvd-3dgs root; the host builds its arguments in its ``__main__`` block, so run it with
    ``python -m v2g.adapters.launch guidedvd -- <args>``, which calls this and then that block):
        >>> import train_guidedvd, v2g                                          # doctest: +SKIP
        >>> from utils.viewcrafter_wrapper import ViewCrafterWrapper            # doctest: +SKIP
        >>> from v2g.adapters import viewcrafter                                # doctest: +SKIP
        >>> adapter = viewcrafter.install(v2g.V2GRegularizer(), train_module=train_guidedvd,
        ...                               wrapper_cls=ViewCrafterWrapper)       # doctest: +SKIP
    """
    adapter = ViewCrafterAdapter(
        regularizer,
        plugin_manager=plugin_manager,
        drift_guard=drift_guard,
        camera_factory=camera_factory,
        start_iteration=start_iteration,
        no_clip_warn_steps=no_clip_warn_steps,
        no_update_warn_steps=no_update_warn_steps,
    )
    return adapter.install_guidedvd(train_module=train_module, wrapper_cls=wrapper_cls, **options)


@hookimpl
def v2g_adapter_info() -> dict[str, str]:
    """Entry-point discovery (group ``v2g``): what this adapter covers and where its guide is."""
    return {
        "name": "viewcrafter",
        "host": "ViewCrafter-style loops (guidedvd-3dgs, official ViewCrafter output)",
        "install": "v2g.adapters.viewcrafter:install",
        "docs": "docs/integration/viewcrafter.md",
    }
