"""Sparse-view splits (3 / 6 / 9 training views + test views) and honest SfM initialisation points.

Split file ``ROOT/split.json``::

    {"train_3": ["a.png", "f.png", "k.png"], "train_6": [...], "train_9": [...], "test": ["b.png", ...]}

Any ``train_<K>`` key may be present; the one for the requested number of views is used and must list exactly
K names. Names must be image names of the scene, each at most once per list; training and test lists must be
non-empty and disjoint.

Default split (no ``split.json``): test = every 8th image in name order (indices 0, 8, 16, ..., the usual LLFF
/ Mip-NeRF 360 protocol), and the K training views are spread evenly over the remaining images:
``rest[round(linspace(0, len(rest) - 1, K))]``.

Sparse-view honesty: the SfM cloud that ships with a dataset was triangulated from **all** its images, test
views included, and its density encodes where every view saw texture. Initialising Gaussians from the full
cloud leaks that information into a "3-view" reconstruction. :func:`init_points_mask` keeps only points
observed by at least two **training** views (points a 3-view SfM run could have triangulated; their positions
still come from the full bundle adjustment, a residual leakage that is small next to the cloud's extent and
density). Far outliers of the cloud (:func:`.points.far_points`) are left out of the initial points too, with
a warning that gives their count.
"""

from __future__ import annotations

import json
import warnings
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from v2g.errors import ConfigError

from .points import FAR_FACTOR, far_points
from .scene import SceneData

__all__ = ["Split", "default_split", "init_points_mask", "load_split"]


@dataclass(frozen=True)
class Split:
    """Image indices of a sparse-view split.

    Attributes:
        train: training image indices (sorted).
        test: test image indices (sorted).
        source: ``"split.json"`` or ``"default"``.
    """

    train: list[int]
    test: list[int]
    source: str


def default_split(num_images: int, views: int, *, test_every: int = 8) -> Split:
    """The documented default split (see the module docstring).

    Raises:
        ConfigError: ``views < 1`` or more training views are asked for than non-test images exist.
    """
    if views < 1:
        raise ConfigError(f"default_split: expected views >= 1, got {views}.", actual=views)
    test = list(range(0, num_images, test_every))
    rest = [i for i in range(num_images) if i % test_every != 0]
    if views > len(rest):
        raise ConfigError(
            f"default_split: {views} training views asked for, but only {len(rest)} of {num_images} "
            f"images are not test views (every {test_every}th).",
            expected=f"<= {len(rest)}",
            actual=views,
        )
    pick = np.round(np.linspace(0, len(rest) - 1, views)).astype(int)
    return Split(sorted({rest[k] for k in pick}), test, "default")


def _indices(scene: SceneData, names: Any, key: str, path: Any) -> list[int]:
    if not isinstance(names, list) or not names:
        raise ConfigError(
            f"load_split: {path} key {key!r} must be a non-empty list of image names, got {names!r}."
        )
    repeated = sorted(n for n, c in Counter(map(str, names)).items() if c > 1)
    if repeated:
        raise ConfigError(
            f"load_split: {path} key {key!r} lists {repeated[:5]} more than once; list each image once.",
            actual=repeated,
        )
    unknown = [n for n in names if n not in scene.names]
    if unknown:
        raise ConfigError(
            f"load_split: {path} key {key!r} names images that are not in the scene: {unknown[:5]} "
            f"(the scene has e.g. {scene.names[:3]}).",
            actual=unknown,
        )
    return sorted({scene.names.index(n) for n in names})


def load_split(scene: SceneData, views: int) -> Split:
    """The split for ``views`` training views: ``scene.root/split.json`` when it exists, else the default.

    Raises:
        ConfigError: the split file is not valid JSON, lacks ``train_<views>`` or ``test``, names unknown
            images, repeats a name, has an empty list, a ``train_<views>`` list of another length than
            ``views``, or its training and test lists overlap; or the default cannot be built.
    """
    path = scene.root / "split.json"
    if not path.is_file():
        return default_split(len(scene), views)
    try:
        spec = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(f"load_split: {path} is not valid JSON ({e}).", actual=str(path)) from e
    if not isinstance(spec, dict):
        raise ConfigError(
            f'load_split: {path} must hold a JSON object {{"train_<K>": [...], "test": [...]}}, got a '
            f"{type(spec).__name__}.",
            actual=type(spec).__name__,
        )
    key = f"train_{views}"
    missing = [k for k in (key, "test") if k not in spec]
    if missing:
        raise ConfigError(
            f"load_split: {path} has no {missing} list (it has {sorted(spec)}); add it or remove the file "
            "to use the default split.",
            expected=[key, "test"],
            actual=sorted(spec),
        )
    train, test = _indices(scene, spec[key], key, path), _indices(scene, spec["test"], "test", path)
    both = sorted(set(train) & set(test))
    if both:
        raise ConfigError(
            f"load_split: {path} lists {[scene.names[i] for i in both]} both in {key!r} and 'test'.",
            actual=both,
        )
    if len(train) != views:
        raise ConfigError(
            f"load_split: {path} key {key!r} lists {len(train)} images, expected {views} (one per training "
            "view); fix the list.",
            expected=views,
            actual=len(train),
        )
    return Split(train, test, "split.json")


def init_points_mask(
    scene: SceneData, train: Any, *, min_views: int = 2, far_factor: float | None = FAR_FACTOR
) -> Tensor:
    """(P,) bool: SfM points seen by at least ``min_views`` distinct training images (honest init), without
    far outliers.

    Args:
        scene: the scene.
        train: training image indices.
        min_views: the minimum number of distinct training views (2: a point those views could triangulate).
        far_factor: leave out points farther than this many median distances from the cloud's median point
            (:func:`.points.far_points`; a warning gives the count); None keeps them.

    Raises:
        ConfigError: ``min_views < 1`` or ``far_factor <= 1``.
    """
    if min_views < 1:
        raise ConfigError(f"init_points_mask: expected min_views >= 1, got {min_views}.", actual=min_views)
    keep = scene.num_views_per_point(torch.as_tensor(list(train), dtype=torch.long)) >= min_views
    if far_factor is not None:
        far = far_points(scene.points, factor=far_factor)
        if bool((far.mask & keep).any()):
            warnings.warn(
                f"init_points_mask: {far.describe()}; {int((far.mask & keep).sum())} of them would seed "
                "Gaussians and are left out (far_factor=None keeps them).",
                stacklevel=2,
            )
        keep = keep & ~far.mask
    return keep
