"""What every command sets up before it trains or evaluates: the device, the renderer, the scene and the restorer.

One place for these so that ``train``, ``render``, ``eval`` and ``bench`` build them the same way (the CLI, the
evaluation and the bench all call here; nothing here imports them).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError, DeviceError

__all__ = [
    "RESTORER_HELP",
    "families",
    "load_scene",
    "make_device",
    "make_renderer_for",
    "make_restorer_for",
    "make_teacher",
    "parse_min_width",
]

RESTORER_HELP = (
    "none | classical | oracle | oracle-Nx (the oracle at N x the training size) | g2v | MODULE:CALLABLE (a "
    "restorer factory)"
)


def make_device(name: str) -> torch.device:
    """``--device`` as a :class:`torch.device`.

    Raises:
        DeviceError: ``cuda`` without a CUDA device.
    """
    if name == "cuda" and not torch.cuda.is_available():
        raise DeviceError(
            "--device cuda: no CUDA device is available to PyTorch (torch.cuda.is_available() is False); use "
            "--device cpu, or install a CUDA build of torch and the 'cuda' extra (pip install 'v2g[cuda]').",
            expected="cuda",
            actual="cpu only",
        )
    return torch.device(name)


def make_renderer_for(device: torch.device) -> Any:
    """The rasteriser of ``device``: gsplat on CUDA, the reference CPU rasteriser otherwise."""
    from .render import make_renderer

    return make_renderer("cuda" if device.type == "cuda" else "cpu")


def load_scene(
    data: str | Path, views: int, downscale: float, *, depth_scale: float | None = None
) -> tuple[Any, Any]:
    """Read the COLMAP scene, its split, and normalise it by the training cameras (sparse-view honest).

    ``data`` is a folder or the name of a generated scene (``demo``, ``orbit``, ``forward``; generated on first use).
    ``depth_scale`` (``--depth-scale``) converts stored depth_gt units to scene units (:mod:`.data.depth`).

    Returns:
        ``(scene, split)``: the normalised :class:`~.data.scene.SceneData` and its :class:`~.data.splits.Split`.

    Raises:
        ConfigError: no such folder, fewer than one view, or a split without test views.
    """
    from .data.colmap import read_colmap
    from .data.scene import normalize_scene
    from .data.splits import load_split
    from .demo_scene.scenes import SCENES, resolve_data

    data = resolve_data(data)
    if not data.is_dir():
        raise ConfigError(
            f"--data: the scene folder {data} does not exist (nor is it a generated scene: "
            f"{', '.join(sorted(SCENES))}).",
            actual=str(data),
        )
    if views < 1:
        raise ConfigError(
            f"--views: expected at least 1 training view, got {views}.", expected=">= 1", actual=views
        )
    scene = read_colmap(data, downscale=downscale, depth_scale=depth_scale)
    split = load_split(scene, views)
    if not split.test:
        raise ConfigError(f"--data: the split of {data} has no test views.", actual=split)
    return normalize_scene(scene, indices=split.train), split


def make_restorer_for(
    name: str, oracle: str | None, scene: Any, args: argparse.Namespace | None = None
) -> Any:
    """The restorer ``--restorer name`` (``--oracle``; the scene's own oracle from its ``scene.json``).

    Raises:
        ConfigError: ``--oracle`` without ``--restorer oracle``, or an oracle restorer with no oracle to use.
    """
    from .restorers.oracle import oracle_scale
    from .restorers.registry import make_restorer

    is_oracle = oracle_scale(name) is not None
    if oracle is not None and not is_oracle:
        raise ConfigError(
            f"--oracle is only used with --restorer oracle (got --restorer {name}).", actual=name
        )
    if name == "g2v":
        from .g2v.restorer import G2VRestorer

        return G2VRestorer.from_cli_args(args if args is not None else argparse.Namespace())
    if not is_oracle:
        return make_restorer(name)
    if oracle is None:  # a scene may name its own oracle (the demo scene does)
        meta = scene.root / "scene.json"
        oracle = json.loads(meta.read_text()).get("oracle") if meta.is_file() else None
        if oracle is None:
            raise ConfigError(
                "--restorer oracle needs --oracle MODULE:CALLABLE (a function fn(K, w2c, height, width) -> (rgb, "
                f"depth) in the dataset's frame), and {scene.root} names none in a scene.json.",
                expected="--oracle MODULE:CALLABLE",
            )
    return make_restorer(name, oracle=oracle, normalization=scene.normalization)


def parse_min_width(text: str) -> int | None:
    """A :class:`v2g.DISTeacher` ``min_finest_width`` written as text: ``none`` (any case) or a positive int.

    Raises:
        ConfigError: anything else (the caller names the option it came from).
    """
    low = text.strip().lower()
    if low == "none":
        return None
    if low.isascii() and low.isdigit() and int(low) >= 1:  # isdigit alone takes '²', which int() refuses
        return int(low)
    raise ConfigError(
        f"expected a width in pixels (an int >= 1) or none, got {text!r}.",
        expected="int >= 1 or none",
        actual=text,
    )


def make_teacher(preset: str = "medium", min_finest_width: int | None = 256) -> Any:
    """The flow teacher of V2G's term: :class:`v2g.DISTeacher` (``train --dis-preset/--dis-min-width``, the
    bench's ``@dis_preset=``/``@dis_min_width=``); the defaults are the regularizer's own teacher.

    Raises:
        ConfigError: an unknown preset or a width that is not a positive int or None (from ``DISTeacher``).
    """
    import v2g

    return v2g.DISTeacher(preset, min_finest_width=min_finest_width)


def families(names: list[str] | None) -> str | tuple[str, ...]:
    """``--families`` as the degrade module takes it; unknown names raise here, before any training."""
    from .restorers.degrade import parse_families

    if not names:
        return "motion"
    return parse_families(names[0] if len(names) == 1 else names)
