"""Restorer registry and the one call the pipeline makes per clip (restore, check, optionally degrade, label).

``make_restorer(name, **options)`` builds ``none``, ``classical``, ``oracle`` or anything registered with
:func:`register_restorer` (the G2V diffusion restorer registers itself as ``g2v``), or a ``"MODULE:CALLABLE"``
factory. :func:`restore_clip` runs a restorer, validates what it returned
(:func:`v2g.frames.check_restored_frames`: float RGB in [0, 1], finite, not constant, the clip's shape; a
depth it returns finite where valid), applies :func:`.degrade.degrade` when asked, and returns a
:class:`.protocol.RestoredClip` whose metadata names the restorer, flags oracle output and records the
artefacts. It is the only place where restore-then-degrade is written: :class:`DegradingRestorer` (a restorer
with its artefact settings bound, as the bench's methods use it) calls it too.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from v2g.errors import ConfigError, ShapeError
from v2g.frames import check_restored_frames

from ..data.cameras import as_cameras
from .classical import ClassicalRestorer
from .degrade import MOTION_PRESERVING, degrade, parse_families
from .none import NoneRestorer
from .oracle import OracleRestorer, load_callable, oracle_scale
from .protocol import ClipToRestore, RestoredClip, Restorer

__all__ = [
    "DegradingRestorer",
    "available_restorers",
    "checked_restore",
    "make_restorer",
    "register_restorer",
    "restore_clip",
]

_FACTORIES: dict[str, Callable[..., Restorer]] = {
    "none": NoneRestorer,
    "classical": ClassicalRestorer,
    "oracle": OracleRestorer,
}


def register_restorer(name: str, factory: Callable[..., Restorer], *, replace: bool = False) -> None:
    """Make ``make_restorer(name, **options)`` call ``factory(**options)``.

    Raises:
        ConfigError: ``name`` is taken and ``replace`` is False.
    """
    if name in _FACTORIES and not replace:
        raise ConfigError(
            f"register_restorer: {name!r} is already registered; pass replace=True to override."
        )
    _FACTORIES[name] = factory


def available_restorers() -> list[str]:
    """The registered names, sorted."""
    return sorted(_FACTORIES)


def make_restorer(name: str, **options: Any) -> Restorer:
    """Build a restorer by name (or ``"MODULE:CALLABLE"`` factory) with keyword options.

    Raises:
        ConfigError: unknown name, options the restorer does not accept, or a factory result without
            ``restore``.
    """
    factory = _FACTORIES.get(name)
    scale = oracle_scale(name)
    if factory is None and scale is not None:  # "oracle-2x": the oracle at 2 x the clip's size
        factory, options = OracleRestorer, {**options, "scale": scale}
    if factory is None:
        if ":" not in name:
            raise ConfigError(
                f"make_restorer: unknown restorer {name!r}; available: {available_restorers()}, 'oracle-Nx' "
                "(the oracle at N x the clip's size) or 'MODULE:CALLABLE'.",
                expected=available_restorers(),
                actual=name,
            )
        factory = load_callable(name, caller="make_restorer")
    try:
        restorer = factory(**options)
    except TypeError as e:
        raise ConfigError(f"make_restorer: {name!r} does not accept options {sorted(options)} ({e}).") from e
    if not callable(getattr(restorer, "restore", None)):
        raise ConfigError(
            f"make_restorer: {name!r} built a {type(restorer).__name__} without a restore() method."
        )
    return restorer


def restorer_name(restorer: Any) -> str:
    """The name a restorer reports (``restorer.name``, else its type's name)."""
    return str(getattr(restorer, "name", type(restorer).__name__))


def checked_restore(restorer: Restorer, clip: ClipToRestore) -> tuple[Tensor, Tensor | None]:
    """Run ``restorer`` on ``clip`` and validate its output.

    Returns:
        The frames (T, 3, H, W) and the restorer's own depth (T, 1, H, W) when it has ``restore_with_depth``
        (the oracle's true depth), else None.

    Raises:
        ShapeError: the restorer returned no tensor, a tensor of another shape than the clip's or an integer
            dtype, or ``restore_with_depth`` returned no ``(frames, depth)`` pair.
        InputError: non-finite, out-of-range (0..255) or constant frames, or non-finite depth where it is
            positive. Every message names the restorer, the frame and the fix.
    """
    source = f"restorer {restorer_name(restorer)!r} on clip {clip.clip_id!r}"
    cams = as_cameras(clip.cameras, clip.height, clip.width)
    depth = None
    if hasattr(restorer, "restore_with_depth"):
        out = restorer.restore_with_depth(clip)
        if not (isinstance(out, (tuple, list)) and len(out) == 2):
            raise ShapeError(
                f"{source}: restore_with_depth must return a (frames (T, 3, H, W), depth (T, 1, H, W)) pair, "
                f"got {type(out).__name__}{'' if not isinstance(out, (tuple, list)) else f' of {len(out)}'}.",
                expected="(frames, depth)",
                actual=type(out).__name__,
            )
        frames, depth = out
        valid = None if not isinstance(depth, Tensor) else depth != 0
        check_restored_frames(
            frames, source=source, cameras=restorer_cameras(cams, frames), depth=depth, depth_valid=valid
        )
    else:
        frames = restorer.restore(clip)
        frames = check_restored_frames(frames, source=source, cameras=restorer_cameras(cams, frames))
    return frames, depth


def restorer_cameras(cameras: Any, frames: Any) -> Any:
    """The clip's cameras at the restorer's resolution: resized (:meth:`v2g.Cameras.resize`) when ``frames`` are
    at least as large as the clip in both axes (a restorer may work at its own, larger resolution), else as they
    are (so that a smaller or malformed output fails validation against the clip's size)."""
    if not isinstance(frames, Tensor) or frames.dim() != 4:
        return cameras
    height, width = int(frames.shape[-2]), int(frames.shape[-1])
    if (
        (height, width) != (cameras.height, cameras.width)
        and height >= cameras.height
        and width >= cameras.width
    ):
        return cameras.resize(height, width)
    return cameras


def restore_clip(
    restorer: Restorer,
    clip: ClipToRestore,
    *,
    degrade_level: float = 0.0,
    families: str | Sequence[str] = MOTION_PRESERVING,
    seed: int = 0,
    feature_size: float | None = None,
) -> RestoredClip:
    """Restore one clip, add simulated artefacts when ``degrade_level > 0``, and label the result.

    The restorer's output is validated first (:func:`checked_restore`). The surface-attached artefact families
    stick to the restorer's own depth when it has one (``restore_with_depth``; the oracle's true depth), else
    to the clip's rendered depth.

    Returns:
        A :class:`RestoredClip` with ``metadata = {"restorer", "oracle", "degrade"}``; its ``depth`` is the
        depth the artefacts stick to and ``true_depth`` says whether that is an oracle's ground truth.

    Raises:
        ShapeError, InputError: see :func:`checked_restore`.
        ConfigError: an unknown artefact family, or ``degrade_level < 0``.
    """
    frames, own_depth = checked_restore(restorer, clip)
    cameras = restorer_cameras(as_cameras(clip.cameras, clip.height, clip.width), frames)
    depth = clip.depths if own_depth is None else own_depth
    if tuple(depth.shape[-2:]) != tuple(
        frames.shape[-2:]
    ):  # a larger restorer grid: nearest keeps depth edges
        depth = torch.nn.functional.interpolate(depth, size=tuple(frames.shape[-2:]), mode="nearest-exact")
    info: dict[str, Any] | None = None
    if degrade_level > 0:
        fams = parse_families(families)
        frames = degrade(
            frames,
            degrade_level,
            fams,
            seed=seed,
            clip_id=clip.clip_id,
            depths=depth,
            cameras=cameras,
            feature_size=feature_size,
        )
        info = {"level": float(degrade_level), "families": list(fams), "seed": int(seed)}
    is_oracle = bool(getattr(restorer, "is_oracle", False))
    meta = {"restorer": restorer_name(restorer), "oracle": is_oracle, "degrade": info}
    return RestoredClip(
        frames=frames,
        cameras=cameras,
        clip_id=clip.clip_id,
        metadata=meta,
        depth=depth,
        true_depth=is_oracle and own_depth is not None,
    )


class DegradingRestorer:
    """A restorer with its simulated artefacts bound: :func:`restore_clip` behind the ``Restorer`` protocol.

    Each restored clip is kept in :attr:`clips` (frames, cameras, the depth the artefacts stuck to, whether
    that depth is an oracle's truth) for teacher diagnostics.

    Args:
        inner: the restorer.
        families: artefact families (empty: none).
        level: degrade level in [0, 1].
        seed: the run's seed (the artefacts are deterministic per ``(seed, clip_id)``).
    """

    def __init__(self, inner: Restorer, families: Sequence[str], level: float, seed: int) -> None:
        self.inner, self.families, self.level, self.seed = inner, tuple(families), float(level), int(seed)
        self.name = restorer_name(inner)
        self.is_oracle = bool(getattr(inner, "is_oracle", False))
        self.clips: dict[str, dict[str, Any]] = {}

    def restore_with_depth(self, clip: ClipToRestore) -> tuple[Tensor, Tensor]:
        """Restored (and degraded) frames (T, 3, H, W) and the depth the artefacts were attached to."""
        level = self.level if self.families else 0.0
        out = restore_clip(self.inner, clip, degrade_level=level, families=self.families, seed=self.seed)
        self.clips[clip.clip_id] = {
            "frames": out.frames.detach().cpu(),
            "cameras": out.cameras,
            "scale": out.frames.shape[-1] / clip.width,  # restorer pixels per render pixel
            "depth": out.depth.detach().cpu(),
            "true_depth": out.true_depth,
        }
        return out.frames, out.depth

    def restore(self, clip: ClipToRestore) -> Tensor:
        """Restored (and degraded) frames (T, 3, H, W) in [0, 1]."""
        return self.restore_with_depth(clip)[0]
