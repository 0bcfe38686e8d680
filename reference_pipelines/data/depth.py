"""Ground-truth depth maps (``ROOT/depth_gt/<stem>.npy``): reading, units, validity, resizing.

Each map is an (H, W) array of camera z-depth **in the units of the scene's COLMAP model** at the image files'
resolution; ``<= 0`` or non-finite means no value. The maps are for evaluation only.

Units: a float map is taken as scene units. An integer map (e.g. uint16 millimetres from a depth sensor) is
refused unless a ``depth_scale`` (scene units per integer step: 0.001 turns millimetres into metres) is given;
the scale multiplies float maps too. An all-invalid map, a file that is not a NumPy ``.npy`` array (a
``.png``/``.exr``/``.tiff`` of the same stem, or a damaged ``.npy``) and a folder without a single map are
errors, so that a depth metric is never silently dropped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from v2g.errors import ConfigError, ShapeError

__all__ = ["DEPTH_SCALE_FLAG", "check_depth_scale", "read_depth_gt", "resize_depth"]

DEPTH_SCALE_FLAG = "--depth-scale"


def resize_depth(depth: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """Resize a z-depth map (H, W) (0 = no value) to ``out_hw`` without inventing depths.

    Depth is never averaged (an average of a foreground and a background depth lies on no surface). When the
    factors are integers, each output pixel takes the **minimum valid** depth of its block (the nearest
    surface, which is what a renderer's front-most opaque surface is; 0 when the block has no valid value).
    Otherwise each output pixel takes the **nearest** input sample at its centre: input coordinate ``(j + 0.5)
    / s`` in the j + 0.5 convention.

    Args:
        depth: (H, W) float z-depth, values ``<= 0`` or non-finite mean none.
        out_hw: (H', W') target size.

    Returns:
        (H', W') float32 depth, 0 where none.
    """
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
    H, W = d.shape
    h, w = out_hw
    if (h, w) == (H, W):
        return d
    if H % h == 0 and W % w == 0:
        fy, fx = H // h, W // w
        blocks = np.where(d > 0, d, np.inf).reshape(h, fy, w, fx)
        out = blocks.min(axis=(1, 3))
        return np.where(np.isfinite(out), out, 0.0).astype(np.float32)
    ys = np.minimum(((np.arange(h) + 0.5) * H / h).astype(np.int64), H - 1)
    xs = np.minimum(((np.arange(w) + 0.5) * W / w).astype(np.int64), W - 1)
    return d[ys[:, None], xs[None, :]]


def check_depth_scale(depth_scale: float | None) -> float | None:
    """``depth_scale`` as a float, or None.

    Raises:
        ConfigError: not a finite number > 0.
    """
    if depth_scale is None:
        return None
    try:
        s = float(depth_scale)
    except (TypeError, ValueError):
        s = math.nan
    if not (math.isfinite(s) and s > 0):
        raise ConfigError(
            f"{DEPTH_SCALE_FLAG}: expected a finite number > 0 (scene units per depth_gt unit, e.g. 0.001 "
            f"for millimetres in a metre scene), got {depth_scale!r}.",
            expected="> 0",
            actual=depth_scale,
        )
    return s


def _load_map(path: Path, file_hw: tuple[int, int], name: str, depth_scale: float | None) -> np.ndarray:
    try:
        d = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise ConfigError(
            f"read_colmap: {path} is not a readable NumPy .npy array ({e}); write depth_gt maps with "
            "numpy.save(path, depth) as (H, W) float32.",
            actual=str(path),
        ) from e
    if not isinstance(d, np.ndarray):  # an .npz archive
        raise ConfigError(
            f"read_colmap: {path} is an .npz archive; save one (H, W) array per .npy.", actual=str(path)
        )
    if d.shape != file_hw:
        raise ShapeError(
            f"read_colmap: {path} has shape {d.shape}, expected {file_hw} (the size of image {name!r}).",
            expected=file_hw,
            actual=d.shape,
        )
    if np.issubdtype(d.dtype, np.integer):
        if depth_scale is None:
            raise ConfigError(
                f"read_colmap: {path} holds integer depth ({d.dtype}), whose units cannot be guessed; pass "
                f"{DEPTH_SCALE_FLAG} S (read_colmap(depth_scale=S)), S = scene units per stored unit (e.g. "
                "0.001 for millimetres when the model is in metres), or save float depth in the model's units.",
                expected="float depth, or a depth_scale",
                actual=str(d.dtype),
            )
    elif not np.issubdtype(d.dtype, np.floating):
        raise ConfigError(
            f"read_colmap: {path} has dtype {d.dtype}; expected float z-depth (or integers with "
            f"{DEPTH_SCALE_FLAG}).",
            actual=str(d.dtype),
        )
    d = d.astype(np.float64) * (1.0 if depth_scale is None else depth_scale)
    if not (np.isfinite(d) & (d > 0)).any():
        raise ConfigError(
            f"read_colmap: {path} has no valid depth (every value is <= 0 or non-finite); fix the map, or "
            "delete it (a view without a map has no ground-truth depth).",
            actual=str(path),
        )
    return d


def read_depth_gt(
    root: Path,
    names: Sequence[str],
    file_hw: tuple[int, int],
    out_hw: tuple[int, int],
    *,
    depth_scale: float | None = None,
) -> Tensor | None:
    """The ground-truth depth (N, H', W') float32 at ``out_hw`` (0 = none), or None without ``depth_gt/``.

    Args:
        root: the scene folder.
        names: the N image names; image ``n`` has the map ``depth_gt/<stem of n>.npy`` (a missing map
            gives zeros).
        file_hw: (H, W) of the image files, which every map must have.
        out_hw: (H', W') the loaded resolution (see :func:`resize_depth`).
        depth_scale: scene units per stored unit (module docstring); required for integer maps.

    Raises:
        ConfigError: an integer map without ``depth_scale``, a map of another dtype, a map without a valid
            value, a map stored in another format than ``.npy`` or unreadable, or no map at all in
            ``depth_gt/``.
        ShapeError: a map's shape differs from ``file_hw``.
    """
    folder = root / "depth_gt"
    if not folder.is_dir():
        return None
    depth_scale = check_depth_scale(depth_scale)
    maps, found = [], 0
    for n in names:
        stem = Path(n).stem
        path = folder / f"{stem}.npy"
        if not path.is_file():
            other = sorted(p.name for p in folder.glob(f"{stem}.*") if p.is_file())
            if other:
                raise ConfigError(
                    f"read_colmap: depth_gt/{other[0]} is not a .npy file; depth_gt maps are read only as "
                    f"NumPy arrays: save it as depth_gt/{stem}.npy (numpy.save, (H, W) float z-depth in scene "
                    "units).",
                    expected=str(path),
                    actual=str(folder / other[0]),
                )
            maps.append(np.zeros(out_hw, np.float32))
            continue
        found += 1
        maps.append(resize_depth(_load_map(path, file_hw, n, depth_scale), out_hw))
    if found == 0:
        raise ConfigError(
            f"read_colmap: {folder} holds no depth map for any of the {len(names)} images (expected "
            f"<image stem>.npy, e.g. {Path(names[0]).stem}.npy); add the maps or remove the folder.",
            actual=str(folder),
        )
    return torch.tensor(np.stack(maps))
