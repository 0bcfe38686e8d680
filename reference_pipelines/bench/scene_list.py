"""The scenes of a bench: ``--data A B C`` or a scenes file, each with a label and optional per-scene options.

Scenes file (``--scenes FILE``), one scene per line, ``#`` starts a comment::

    # FOLDER-or-NAME [name=LABEL] [downscale=F] [views=3,6,9] [gt_points=FILE] [tau=T]
    /data/mipnerf360/garden   downscale=4
    /data/tnt/Ignatius        gt_points=/data/tnt/Ignatius.ply name=ignatius
    orbit

Relative folders and files are relative to the scenes file. A scene's options override the bench's
``--downscale``, ``--views``, ``--gt-points`` and ``--tau`` for that scene only. Names that are not folders are
resolved by the caller's ``resolve`` (the CLI passes the generated-scene resolver: ``demo``, ``orbit``,
``forward``).
"""

from __future__ import annotations

import re
import shlex
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from v2g.errors import ConfigError

__all__ = ["OPTIONS", "BenchScene", "parse_scene_line", "read_scenes_file", "scenes_from_data"]

OPTIONS = ("name", "downscale", "views", "gt_points", "tau")
"""The per-scene options of a scenes-file line."""

Resolve = Callable[[str], Path]
_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class BenchScene:
    """One scene of a bench.

    Attributes:
        label: its name in tables and its folder under ``OUT/scenes`` (letters, digits, ``. _ -``).
        data: the scene folder (COLMAP layout).
        downscale: image downscale factor (None: the bench's).
        views: training-view settings (None: the bench's).
        gt_points: F-score reference points file (None: the bench's).
        tau: F-score threshold in dataset units (None: the bench's).
    """

    label: str
    data: Path
    downscale: float | None = None
    views: tuple[int, ...] | None = None
    gt_points: Path | None = None
    tau: float | None = None


def _label(name: str, where: str) -> str:
    if not _LABEL.match(name):
        raise ConfigError(
            f"{where}: scene name {name!r} must be letters, digits, '.', '_' or '-' (it names a folder); "
            "set one with name=LABEL.",
            actual=name,
        )
    return name


def _resolved(entry: str, resolve: Resolve | None, base: Path | None) -> tuple[Path, str]:
    """The folder of ``entry`` and its default label (a generated scene keeps its name)."""
    path = Path(entry).expanduser()
    if base is not None and not path.is_absolute():
        path = base / path
    if path.is_dir():
        return path, path.resolve().name
    if resolve is None:
        raise ConfigError(f"--data: the scene folder {path} does not exist.", actual=entry)
    return Path(resolve(entry)), Path(entry).name


def parse_scene_line(
    line: str, *, resolve: Resolve | None = None, base: Path | None = None
) -> BenchScene | None:
    """One line of a scenes file (None for blank and comment lines).

    Raises:
        ConfigError: an unknown option, a malformed value, or a folder that does not exist (and is no name
            ``resolve`` knows).
    """
    text = line.split("#", 1)[0].strip()
    if not text:
        return None
    entry, *opts = shlex.split(text)
    kw: dict[str, str] = {}
    for o in opts:
        k, sep, v = o.partition("=")
        if not sep or k not in OPTIONS:
            raise ConfigError(
                f"--scenes: {line.strip()!r}: expected options KEY=VALUE with KEY one of {list(OPTIONS)}, got {o!r}.",
                actual=o,
            )
        kw[k] = v
    data, default = _resolved(entry, resolve, base)
    try:
        downscale = float(kw["downscale"]) if "downscale" in kw else None
        tau = float(kw["tau"]) if "tau" in kw else None
        views = tuple(int(v) for v in kw["views"].split(",")) if "views" in kw else None
    except ValueError as e:
        raise ConfigError(f"--scenes: {line.strip()!r}: {e}; expected numbers (views=3,6,9).") from None
    if downscale is not None and not downscale > 0:
        raise ConfigError(f"--scenes: {line.strip()!r}: downscale must be > 0, got {downscale}.")
    if views is not None and (not views or min(views) < 1):
        raise ConfigError(f"--scenes: {line.strip()!r}: views must be >= 1, got {views}.")
    gt = kw.get("gt_points")
    gt_path = None if gt is None else (Path(gt) if base is None or Path(gt).is_absolute() else base / gt)
    return BenchScene(_label(kw.get("name", default), "--scenes"), data, downscale, views, gt_path, tau)


def read_scenes_file(path: str | Path, *, resolve: Resolve | None = None) -> list[BenchScene]:
    """The scenes of a scenes file (see the module docstring); labels must be distinct.

    Raises:
        ConfigError: no such file, no scene in it, a bad line, or two scenes with one label.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--scenes: the scenes file {p} does not exist.", actual=str(p))
    scenes = [
        s
        for ln in p.read_text(encoding="utf-8").splitlines()
        if (s := parse_scene_line(ln, resolve=resolve, base=p.parent))
    ]
    if not scenes:
        raise ConfigError(f"--scenes: {p} names no scene (one folder or name per line).", actual=str(p))
    return _distinct(scenes)


def scenes_from_data(data: Sequence[str], *, resolve: Resolve | None = None) -> list[BenchScene]:
    """The scenes of ``--data A B C`` (folders or names ``resolve`` knows), labelled by their folder or name.

    Raises:
        ConfigError: a folder that does not exist, or two scenes with one label (use a scenes file with
            ``name=``).
    """
    scenes = []
    for d in data:
        path, label = _resolved(d, resolve, None)
        scenes.append(BenchScene(_label(label, "--data"), path))
    return _distinct(scenes)


def _distinct(scenes: list[BenchScene]) -> list[BenchScene]:
    labels = [s.label for s in scenes]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise ConfigError(
            f"bench scenes: the names {dup} occur more than once; give each scene its own name (a scenes file "
            "line with name=LABEL).",
            actual=labels,
        )
    return scenes
