"""The pseudo-view store of the co-refinement loop: the restored frames of the current round, their cameras and the
cached target depth of each frame, in one place keyed by ``(clip_id, t)``.

The loop (:mod:`.corefine`) fills one store per restoration round (:meth:`PseudoViews.add_clip` for each clip),
draws one pseudo view per co-refinement step (:meth:`PseudoViews.sample`), and, in V2G's default
``loop.v2g_target_depth = "cached"`` mode, keeps the latest render of each frame as the target depth that masks
V2G's occlusions (:meth:`PseudoViews.cached_depth`, :meth:`PseudoViews.refresh_depth`). The regularizer keeps its
own copy of the clips (teacher flows, pair geometry); the store is the pipeline's side.

Convention:
    - Frames ``(T, 3, H, W)`` float in [0, 1], stored where they were given (the loop keeps them on the CPU).
    - Cameras :class:`v2g.Cameras` (K in pixels at H x W, world-to-camera ``w2c`` in OpenCV axes), as given.
    - Depths ``(1, 1, H, W)`` camera z-depth per frame, detached, on the renderer's device.
    - Views are numbered ``0 .. len - 1`` in the order they were added: clip by clip, ``t`` ascending (the
      number is what the loop logs as the step's pseudo view).

Checkpoints: :meth:`PseudoViews.state_dict` (version 2) holds the frames, cameras and depths; the layout written
before the store existed (a flat frame buffer plus a separate ``"clip/t"`` depth dictionary) is read through
:func:`legacy_state_dict`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

import v2g
from v2g._checks import check_map, check_spatial
from v2g.errors import ConfigError, ShapeError

__all__ = ["STATE_VERSION", "PseudoView", "PseudoViews", "legacy_state_dict"]

#: The :meth:`PseudoViews.state_dict` layout version (1: the flat buffer of before, see :func:`legacy_state_dict`).
STATE_VERSION = 2


@dataclass(frozen=True)
class PseudoView:
    """One pseudo view of the store.

    Attributes:
        index: its number in the store (``0 .. len - 1``, the order of :meth:`PseudoViews.add_clip`).
        clip_id: its clip.
        t: its frame index in the clip.
        frame: (1, 3, H, W) the restored frame in [0, 1].
        K: (1, 3, 3) intrinsics in pixels at H x W.
        w2c: (1, 4, 4) world-to-camera, OpenCV axes.
    """

    index: int
    clip_id: str
    t: int
    frame: Tensor
    K: Tensor
    w2c: Tensor


@dataclass
class _Clip:
    frames: Tensor  # (T, 3, H, W)
    cameras: v2g.Cameras  # T cameras at H x W
    depths: dict[int, Tensor] = field(default_factory=dict)  # t -> (1, 1, H, W) latest detached depth


class PseudoViews:
    """The pseudo views of one restoration round: frames, cameras and cached depth by ``(clip_id, t)``.

    Example:
        >>> import torch, v2g
        >>> K = torch.tensor([[8.0, 0, 4], [0, 8.0, 4], [0, 0, 1]]).expand(2, 3, 3)
        >>> store = PseudoViews()
        >>> store.add_clip("r0c0", torch.rand(2, 3, 8, 8), v2g.Cameras(K, torch.eye(4).expand(2, 4, 4), 8, 8))
        >>> view = store.sample(torch.Generator().manual_seed(0))
        >>> len(store), view.clip_id, tuple(view.frame.shape)
        (2, 'r0c0', (1, 3, 8, 8))
    """

    def __init__(self) -> None:
        self._clips: dict[str, _Clip] = {}
        self._views: list[tuple[str, int]] = []  # view number -> (clip_id, t)

    # -- filling ----------------------------------------------------------------------------------------------------
    def add_clip(
        self, clip_id: str, frames: Tensor, cameras: v2g.Cameras, *, depths: Tensor | None = None
    ) -> None:
        """Add a restored clip; its frames become views ``len .. len + T - 1``.

        Args:
            clip_id: the clip's id (unique in the store; the regularizer's id of the same clip).
            frames: (T, 3, H, W) restored frames in [0, 1].
            cameras: T cameras at H x W.
            depths: optional (T, 1, H, W) rendered depth of the clip, cached per frame as the frames' target
                depth (stored as the views ``depths[t : t + 1]``, not copied).

        Raises:
            ConfigError: ``clip_id`` is already in the store.
            ShapeError: ``frames`` is not (T, 3, H, W) at the cameras' size and count, or ``depths`` not
                (T, 1, H, W).
        """
        fn = "PseudoViews.add_clip"
        if clip_id in self._clips:
            raise ConfigError(f"{fn}: clip {clip_id!r} is already in the store; clip ids must be unique.")
        frames = check_map(fn, "frames", frames, 3)
        check_spatial(fn, "frames", frames, len(cameras), cameras.height, cameras.width)
        clip = _Clip(frames, cameras)
        if depths is not None:
            depths = check_map(fn, "depths", depths, 1)
            if depths.shape[0] != frames.shape[0] or depths.shape[-2:] != frames.shape[-2:]:
                raise ShapeError(
                    f"{fn}: expected depths of shape {(frames.shape[0], 1, *frames.shape[-2:])} like frames, got "
                    f"{tuple(depths.shape)}.",
                    expected=(frames.shape[0], 1, *frames.shape[-2:]),
                    actual=tuple(depths.shape),
                )
            clip.depths = {t: depths[t : t + 1] for t in range(depths.shape[0])}
        self._clips[clip_id] = clip
        self._views += [(clip_id, t) for t in range(frames.shape[0])]

    # -- reading ----------------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        """The number of views (frames of all clips)."""
        return len(self._views)

    @property
    def clip_ids(self) -> list[str]:
        """The clips in the order they were added."""
        return list(self._clips)

    def frames(self, clip_id: str) -> Tensor:
        """(T, 3, H, W) the restored frames of ``clip_id``."""
        return self._clip(clip_id).frames

    def cameras(self, clip_id: str) -> v2g.Cameras:
        """The T cameras of ``clip_id``."""
        return self._clip(clip_id).cameras

    def view(self, index: int) -> PseudoView:
        """View number ``index`` (``0 .. len - 1``).

        Raises:
            IndexError: ``index`` is out of range.
        """
        if not 0 <= index < len(self._views):
            raise IndexError(f"PseudoViews.view: index {index} out of range for {len(self._views)} views.")
        clip_id, t = self._views[index]
        clip = self._clips[clip_id]
        return PseudoView(
            index,
            clip_id,
            t,
            clip.frames[t : t + 1],
            clip.cameras.K[t : t + 1],
            clip.cameras.w2c[t : t + 1],
        )

    def sample(self, generator: torch.Generator) -> PseudoView:
        """One view drawn uniformly with ``generator`` (one ``torch.randint`` draw over ``len`` views).

        Raises:
            ConfigError: the store is empty.
        """
        if not self._views:
            raise ConfigError("PseudoViews.sample: the store is empty; add the round's clips first.")
        return self.view(int(torch.randint(len(self._views), (1,), generator=generator)))

    # -- cached depth -----------------------------------------------------------------------------------------------
    @property
    def num_cached_depths(self) -> int:
        """How many frames have a cached depth."""
        return sum(len(c.depths) for c in self._clips.values())

    def cached_depth(self, clip_id: str, t: int) -> Tensor:
        """(1, 1, H, W) the latest cached depth of frame ``t`` of ``clip_id``.

        Raises:
            ConfigError: the frame has no cached depth (its clip was added without ``depths``).
        """
        clip = self._clip(clip_id)
        if t not in clip.depths:
            raise ConfigError(
                f"PseudoViews.cached_depth: frame {t} of clip {clip_id!r} has no cached depth; add the clip with "
                "depths= (the loop does so with loop.v2g_target_depth='cached')."
            )
        return clip.depths[t]

    def refresh_depth(self, clip_id: str, t: int, depth: Tensor) -> None:
        """Replace the cached depth of frame ``t`` of ``clip_id`` with ``depth`` (1, 1, H, W), detached.

        Raises:
            ConfigError: no such frame.
            ShapeError: ``depth`` is not (1, 1, H, W) at the clip's size.
        """
        fn = "PseudoViews.refresh_depth"
        clip = self._clip(clip_id)
        if not 0 <= t < clip.frames.shape[0]:
            raise ConfigError(f"{fn}: clip {clip_id!r} has {clip.frames.shape[0]} frames, no frame {t}.")
        depth = check_map(fn, "depth", depth, 1)
        check_spatial(fn, "depth", depth, 1, clip.cameras.height, clip.cameras.width)
        clip.depths[t] = depth.detach()

    def _clip(self, clip_id: str) -> _Clip:
        if clip_id not in self._clips:
            raise ConfigError(
                f"PseudoViews: no clip {clip_id!r} in the store (it holds {self.clip_ids}).",
                expected=self.clip_ids,
                actual=clip_id,
            )
        return self._clips[clip_id]

    # -- checkpoints ------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything the store holds, for ``torch.save``: ``{"version": 2, "clips": [{"clip_id", "frames", "K",
        "w2c", "height", "width", "depths": {t: (1, 1, H, W) on the CPU}}, ...]}`` in the order of the clips."""
        return {
            "version": STATE_VERSION,
            "clips": [
                {
                    "clip_id": clip_id,
                    "frames": c.frames,
                    "K": c.cameras.K,
                    "w2c": c.cameras.w2c,
                    "height": c.cameras.height,
                    "width": c.cameras.width,
                    "depths": {t: d.cpu() for t, d in c.depths.items()},
                }
                for clip_id, c in self._clips.items()
            ],
        }

    def load_state_dict(
        self, state: dict[str, Any], *, depth_device: torch.device | str | None = None
    ) -> None:
        """Replace the store's contents with ``state`` (:meth:`state_dict`).

        Args:
            state: a :meth:`state_dict` (version 2; convert the layout of before with :func:`legacy_state_dict`).
            depth_device: where the cached depths go (the renderer's device); default: the CPU.

        Raises:
            ConfigError: ``state`` is not a version-2 store state (the message names the conversion).
        """
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION or "clips" not in state:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise ConfigError(
                f"PseudoViews.load_state_dict: expected a store state of version {STATE_VERSION}, got version "
                f"{got!r}; the flat pseudo-view buffer of older checkpoints goes through legacy_state_dict().",
                expected=STATE_VERSION,
                actual=got,
            )
        loaded = PseudoViews()  # filled aside: a state that fails a check leaves this store as it was
        for c in state["clips"]:
            clip_id = str(c["clip_id"])
            loaded.add_clip(
                clip_id, c["frames"], v2g.Cameras(c["K"], c["w2c"], int(c["height"]), int(c["width"]))
            )
            loaded._clips[clip_id].depths = {
                int(t): d.to(depth_device or "cpu") for t, d in c["depths"].items()
            }
        self._clips, self._views = loaded._clips, loaded._views


def legacy_state_dict(buffer: dict[str, Any] | None, depth_cache: dict[str, Tensor]) -> dict[str, Any]:
    """The :meth:`PseudoViews.state_dict` of a checkpoint written before the store existed.

    Such a checkpoint held the pseudo views as one flat buffer (``"pseudo"``: ``frames`` (M, 3, H, W), ``K``
    (M, 3, 3), ``w2c`` (M, 4, 4), ``clip_ids`` and ``frame_index`` per frame, or None before the first round) and
    the cached depths apart (``"depth_cache"``: ``"clip/t"`` -> (1, 1, H, W)).

    Args:
        buffer: the old ``"pseudo"`` entry.
        depth_cache: the old ``"depth_cache"`` entry.

    Returns:
        The version-2 state, views in the same order.

    Raises:
        ConfigError: the buffer's frames of one clip are not contiguous and in order ``0 .. T - 1``.
    """
    clips: list[dict[str, Any]] = []
    if buffer is not None:
        frames, K, w2c = buffer["frames"], buffer["K"], buffer["w2c"]
        ids, index = list(buffer["clip_ids"]), [int(i) for i in buffer["frame_index"]]
        height, width = int(frames.shape[-2]), int(frames.shape[-1])
        start = 0
        while start < len(ids):
            end = start
            while end < len(ids) and ids[end] == ids[start]:
                end += 1
            if index[start:end] != list(range(end - start)) or any(c["clip_id"] == ids[start] for c in clips):
                raise ConfigError(
                    f"legacy_state_dict: the old pseudo-view buffer's clip {ids[start]!r} is not stored as "
                    "contiguous frames 0 .. T - 1; the checkpoint cannot be read."
                )
            clips.append(
                {
                    "clip_id": ids[start],
                    "frames": frames[start:end],
                    "K": K[start:end],
                    "w2c": w2c[start:end],
                    "height": height,
                    "width": width,
                    "depths": {},
                }
            )
            start = end
    by_id = {c["clip_id"]: c for c in clips}
    for key, depth in depth_cache.items():
        clip_id, _, t = key.rpartition("/")
        if clip_id not in by_id:
            raise ConfigError(
                f"legacy_state_dict: the old depth cache has {key!r} but the buffer has no clip {clip_id!r}.",
                actual=key,
            )
        by_id[clip_id]["depths"][int(t)] = depth
    return {"version": STATE_VERSION, "clips": clips}
