"""Generate the embedded demo scene, deterministically, into a cache folder in the standard COLMAP layout.

``ensure_demo_scene()`` returns the folder, generating it on first use (a few seconds)::

    <cache>/demo_scene_v1/
        images/view_000.png ... view_027.png   256 x 192 renders of the procedural room
        sparse/0/*.bin                         PINHOLE cameras, poses, SfM-like points + tracks
        depth_gt/view_000.npy ...              exact float32 camera z-depth (0 = empty)
        split.json                             train_3 / train_6 / train_9 / test (the default rule)
        scene.json                             version, sizes, the oracle's MODULE:CALLABLE

``<cache>`` is the ``cache_dir`` argument, else ``$V2G_CACHE``, else ``~/.cache/v2g``.

The camera path: 28 views on a 160-degree arc (radius 3.4 m, height 1.25 m +- 0.25 m) around the objects, each
looking at a slightly jittered point near the scene centre. Under the default split the three training views
are about 80 degrees apart, so several box faces, the sphere's sides and parts of the walls are seen by one
training view only: 3-view reconstruction is genuinely ambiguous there (depth cannot be triangulated from one
view), which is where pseudo-views and V2G must help.

SfM points: surface points at a regular pixel grid of every other view, back-projected with the exact depth
and kept when at least two views see them (depth test against the other views' exact depth maps); each
observation's keypoint is the point's exact projection. They imitate a dense SfM cloud without its noise. All
training and test views contribute, as in a real dataset's cloud: use
:func:`v2g.reference_pipelines.data.splits.init_points_mask` for sparse-view-honest initialisation.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ..data.colmap import write_colmap
from ..data.splits import default_split
from ..loop.trajectories import look_at
from .geometry import demo_geometry, render_views

__all__ = [
    "DEMO_VERSION",
    "demo_cameras",
    "demo_scene_dir",
    "ensure_demo_scene",
    "ensure_generated",
    "generate_demo_scene",
    "write_scene",
]

DEMO_VERSION = 1
ORACLE_SPEC = "v2g.reference_pipelines.demo_scene.oracle:demo_oracle"
_UP = np.array([0.0, 0.0, 1.0])
FOCAL_PER_WIDTH = 0.86
NATIVE_WIDTH = 256


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """The folder of the generated scenes: ``cache_dir``, else ``$V2G_CACHE``, else ``~/.cache/v2g``."""
    root = (
        Path(cache_dir)
        if cache_dir is not None
        else Path(os.environ.get("V2G_CACHE") or Path.home() / ".cache/v2g")
    )
    return root.expanduser()


def demo_scene_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """The demo scene's folder ``<cache>/demo_scene_v<DEMO_VERSION>`` (``<cache>``: module docstring)."""
    return cache_root(cache_dir) / f"demo_scene_v{DEMO_VERSION}"


def demo_cameras(num_views: int = 28, width: int = 256, height: int = 192) -> tuple[np.ndarray, np.ndarray]:
    """The demo camera path: K (N, 3, 3) and w2c (N, 4, 4) float64 (see the module docstring)."""
    phi = np.radians(np.linspace(-80.0, 80.0, num_views))
    target = demo_geometry().look_at
    eye = np.stack(
        [target[0] + 3.4 * np.cos(phi), target[1] + 3.4 * np.sin(phi), 1.25 + 0.25 * np.sin(3 * phi)], 1
    )
    jitter = np.random.default_rng(1234).uniform(-0.15, 0.15, (num_views, 3)) * [1.0, 1.0, 0.5]
    w2c = look_at(eye, target + jitter, _UP).numpy()
    f = FOCAL_PER_WIDTH * width  # ~60 degrees horizontal field of view
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    return np.repeat(K[None], num_views, 0), w2c


def _sfm_points(K, w2c, rgb, depth, *, stride: int, rel_tol: float = 5e-3, seed: int = 0):
    N, H, W = depth.shape
    rng = np.random.default_rng(seed)
    pts, cols = [], []
    for k in range(0, N, 2):
        ys, xs = np.mgrid[stride // 2 : H : stride, stride // 2 : W : stride]
        ys, xs = ys.ravel(), xs.ravel()
        keep = depth[k, ys, xs] > 0
        ys, xs = ys[keep], xs[keep]
        z = depth[k, ys, xs].astype(np.float64)
        pix = np.stack(
            [xs + 0.5, ys + 0.5, np.ones_like(z)], 1
        )  # pixel centres: depth and colour are exact there
        Xc = (pix @ np.linalg.inv(K[k]).T) * z[:, None]
        R, t = w2c[k, :3, :3], w2c[k, :3, 3]
        pts.append((Xc - t) @ R)
        cols.append(rgb[k, ys, xs])
    X, C = np.concatenate(pts), np.concatenate(cols)
    tracks: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(len(X))]
    for i in range(N):
        Xc = X @ w2c[i, :3, :3].T + w2c[i, :3, 3]
        uv = Xc @ K[i].T
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = uv[:, 0] / z, uv[:, 1] / z
        inside = (z > 1e-6) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        ju = np.clip(np.floor(np.nan_to_num(u)), 0, W - 1).astype(int)
        iv = np.clip(np.floor(np.nan_to_num(v)), 0, H - 1).astype(int)
        d = depth[i, iv, ju]
        seen = inside & (d > 0) & (np.abs(d - z) <= rel_tol * z)
        for p in np.nonzero(seen)[0]:
            tracks[p].append((i, np.array([u[p], v[p]])))
    keep = [p for p in range(len(X)) if len(tracks[p]) >= 2]
    order = rng.permutation(len(keep))  # points in no particular order, as SfM gives them
    keep = [keep[o] for o in order]
    return X[keep], C[keep], [tracks[p] for p in keep]


def generate_demo_scene(
    out_dir: str | os.PathLike,
    *,
    num_views: int = 28,
    width: int = 256,
    height: int = 192,
    point_stride: int = 12,
) -> Path:
    """Write the demo scene to ``out_dir`` (overwriting files there); see the module docstring.

    Returns:
        ``out_dir``.
    """
    K, w2c = demo_cameras(num_views, width, height)
    rgb, depth = render_views(K, w2c, height, width, supersample=1)
    return write_scene(
        Path(out_dir), K, w2c, rgb, depth, version=DEMO_VERSION, oracle=ORACLE_SPEC, point_stride=point_stride
    )


def write_scene(
    out: Path,
    K: np.ndarray,
    w2c: np.ndarray,
    rgb: np.ndarray,
    depth: np.ndarray,
    *,
    version: int,
    oracle: str,
    point_stride: int = 12,
    extra: dict | None = None,
    train_views: Callable[[int, int, list[int]], list[int]] | None = None,
) -> Path:
    """Write rendered views in the demo's layout (module docstring): images, exact depth, COLMAP model with
    SfM-like points, the default split and ``scene.json`` (``extra`` entries appended).

    Args:
        out: the folder (created).
        K: (N, 3, 3), w2c: (N, 4, 4) float64 cameras; rgb (N, H, W, 3) in [0, 1]; depth (N, H, W), 0 = empty.
        train_views: ``fn(num_views, views, test) -> training indices`` (default: the default split's rule).
    """
    num_views, height, width = depth.shape
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depth_gt").mkdir(exist_ok=True)
    names = [f"view_{i:03d}.png" for i in range(num_views)]
    for i, name in enumerate(names):
        img = np.round(rgb[i] * 255.0).astype(np.uint8)[..., ::-1]
        cv2.imwrite(str(out / "images" / name), img)
        np.save(out / "depth_gt" / f"view_{i:03d}.npy", depth[i])
    X, C, tracks = _sfm_points(K, w2c, rgb, depth, stride=point_stride)
    write_colmap(out, names, K, w2c, height, width, X, C, tracks)
    test = default_split(num_views, 3).test
    split = {"test": [names[i] for i in test]}
    for views in (3, 6, 9):
        if views > num_views - len(test):  # tiny test scenes only
            continue
        train = (
            default_split(num_views, views).train
            if train_views is None
            else train_views(num_views, views, test)
        )
        split[f"train_{views}"] = [names[i] for i in train]
    (out / "split.json").write_text(json.dumps(split, indent=1))
    meta = {
        "version": version,
        "num_views": num_views,
        "width": width,
        "height": height,
        "num_points": len(X),
        "world_up": _UP.tolist(),
        "oracle": oracle,
        "depth": "depth_gt/<stem>.npy: exact camera z-depth from the analytic ray caster, 0 = empty",
        **(extra or {}),
    }
    (out / "scene.json").write_text(json.dumps(meta, indent=1))
    return out


def ensure_demo_scene(cache_dir: str | os.PathLike | None = None, *, force: bool = False) -> Path:
    """Return the demo scene folder, generating it first when it is missing, incomplete or ``force`` is set.

    Generation writes into a temporary sibling folder and renames it into place, so an interrupted run never
    leaves a half-written scene behind (and two processes generating at once both end with a complete one).
    """
    return ensure_generated(demo_scene_dir(cache_dir), DEMO_VERSION, generate_demo_scene, force=force)


def _has_version(marker: Path, version: int) -> bool:
    try:
        return marker.is_file() and json.loads(marker.read_text()).get("version") == version
    except (json.JSONDecodeError, OSError):
        return False


def ensure_generated(
    target: Path, version: int, generate: Callable[[Path], object], *, force: bool = False
) -> Path:
    """``target`` when its ``scene.json`` has ``version``, else ``generate(tmp)`` renamed atomically into place.

    When another process finished the same scene while this one generated, its copy is kept (processes may be
    reading it already) and this one's is dropped: the two are identical.
    """
    marker = target / "scene.json"
    if not force and _has_version(marker, version):
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        generate(tmp)
        if not force and _has_version(marker, version):
            return target
        if target.exists():
            shutil.rmtree(target, ignore_errors=True)
        try:
            os.replace(tmp, target)
        except OSError:  # another process won the race: its scene is identical
            if not marker.is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target
