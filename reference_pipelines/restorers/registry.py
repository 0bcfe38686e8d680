"""Restorer registry and the one call the pipeline makes per clip (restore, optionally degrade, label).

``make_restorer(name, **options)`` builds ``none``, ``classical``, ``oracle`` or anything registered with
:func:`register_restorer` (the G2V diffusion restorer registers itself as ``g2v``), or a ``"MODULE:CALLABLE"``
factory. :func:`restore_clip` runs a restorer, applies :func:`.degrade.degrade` when asked, and returns a
:class:`.protocol.RestoredClip` whose metadata names the restorer, flags oracle output and records the
artefacts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from v2g.errors import ConfigError

from .classical import ClassicalRestorer
from .degrade import MOTION_PRESERVING, degrade, parse_families
from .none import NoneRestorer
from .oracle import OracleRestorer, load_callable
from .protocol import ClipToRestore, RestoredClip, Restorer

__all__ = ["available_restorers", "make_restorer", "register_restorer", "restore_clip"]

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
    if factory is None:
        if ":" not in name:
            raise ConfigError(
                f"make_restorer: unknown restorer {name!r}; available: {available_restorers()} or "
                "'MODULE:CALLABLE'.",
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

    The surface-attached artefact families stick to the restorer's own depth when it has one
    (``restore_with_depth``; the oracle's true depth), else to the clip's rendered depth.

    Returns:
        A :class:`RestoredClip` with ``metadata = {"restorer", "oracle", "degrade"}``.
    """
    if hasattr(restorer, "restore_with_depth"):
        frames, depth = restorer.restore_with_depth(clip)
    else:
        frames, depth = restorer.restore(clip), clip.depths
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
            cameras=clip.cameras,
            feature_size=feature_size,
        )
        info = {"level": float(degrade_level), "families": list(fams), "seed": int(seed)}
    meta = {
        "restorer": getattr(restorer, "name", type(restorer).__name__),
        "oracle": bool(getattr(restorer, "is_oracle", False)),
        "degrade": info,
    }
    return RestoredClip(frames=frames, cameras=clip.cameras, clip_id=clip.clip_id, metadata=meta)
