"""Read (and write) scenes in the standard COLMAP layout with pycolmap 4.x.

Layout read by :func:`read_colmap`::

    ROOT/images/<name>        the photographs (any format OpenCV reads); ``images_dir`` picks another folder
    ROOT/sparse/0/            cameras, images, points3D (``.bin`` or ``.txt``; pycolmap reads both)
    ROOT/depth_gt/<stem>.npy  optional ground-truth camera z-depth, float32 (H, W) at the images'
                              resolution, 0 = no value; for evaluation only
    ROOT/split.json           optional sparse-view split (see :mod:`.splits`)

Only pinhole models (``PINHOLE``, ``SIMPLE_PINHOLE``) are accepted: the renderer and V2G's reprojection assume
an undistorted pinhole image. Other models raise an error that names COLMAP's undistorter.

Convention:
    - ``w2c`` (N, 4, 4) world-to-camera, OpenCV axes (= COLMAP ``cam_from_world``), in the dataset's own
      frame.
    - ``K`` (N, 3, 3) in pixels for the loaded (possibly downscaled) resolution; COLMAP pixel convention, the
      centre of pixel index j is at j + 0.5. Downscaling to (W', H') multiplies row 0 of K by ``sx = W'/W``
      and row 1 by ``sy = H'/H`` exactly, and keypoints by the same factors, so a 3D point projects to the
      same image location.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from v2g.errors import ConfigError, MissingDependencyError, ShapeError

from .scene import SceneData, resize_depth

__all__ = ["PINHOLE_MODELS", "read_colmap", "write_colmap"]

PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
_UNDISTORT_HINT = (
    "undistort the images first: `colmap image_undistorter --image_path ROOT/images "
    "--input_path ROOT/sparse/0 --output_path ROOT_undistorted --output_type COLMAP` and use "
    "ROOT_undistorted (its sparse/ folder goes into sparse/0)"
)


def _pycolmap():
    try:
        import pycolmap
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise MissingDependencyError(
            "reading COLMAP scenes needs pycolmap: pip install 'v2g[pipeline]'",
            expected="pycolmap",
            actual=None,
        ) from e
    return pycolmap


def _sparse_dir(root: Path) -> Path:
    for cand in (root / "sparse" / "0", root / "sparse"):
        if any((cand / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            return cand
    raise ConfigError(
        f"read_colmap: no COLMAP model under {root / 'sparse' / '0'} "
        "(expected cameras/images/points3D .bin or .txt). "
        "Run COLMAP's mapper (or `colmap model_converter`) so that ROOT/sparse/0 holds the model.",
        expected=str(root / "sparse" / "0"),
        actual=None,
    )


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ConfigError(f"read_colmap: OpenCV cannot read the image {path}.", actual=str(path))
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3][..., ::-1]  # BGR(A) -> RGB
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    return np.ascontiguousarray(img, dtype=np.float32) / scale


def _target_size(width: int, height: int, downscale: float) -> tuple[int, int]:
    if not downscale >= 1.0:
        raise ConfigError(
            f"read_colmap: expected downscale >= 1, got {downscale}.", expected=">= 1", actual=downscale
        )
    return max(1, round(width / downscale)), max(1, round(height / downscale))


def read_colmap(
    root: str | os.PathLike,
    *,
    downscale: float = 1.0,
    images_dir: str = "images",
    load_images: bool = True,
) -> SceneData:
    """Read a COLMAP scene (images, pinhole cameras, poses, SfM points with tracks, optional ``depth_gt``).

    Images are ordered by name; an image's index is its position in that order (tracks and splits use it).

    Args:
        root: the scene folder holding ``images/`` and ``sparse/0``.
        downscale: divide the resolution by this factor (>= 1); the new size is ``round(W / downscale)`` x
            ``round(H / downscale)`` and K, keypoints and depth_gt follow exactly (see the module docstring).
            Images are resized with ``cv2.INTER_AREA``; depth_gt as documented in :func:`.scene.resize_depth`.
        images_dir: the image folder under ``root`` (e.g. ``"images_4"`` for pre-shrunk 3DGS datasets; the
            model's camera size is then rescaled to the files' size, which must match up to rounding).
        load_images: load all images now into ``SceneData.images``; False keeps them on disk
            (``SceneData.image(i)`` loads one).

    Returns:
        A :class:`SceneData` in the dataset's own world frame.

    Raises:
        ConfigError: a folder or image file is missing or unreadable, a camera model is not pinhole, the model
            has no images, or ``downscale < 1``.
        ShapeError: the images do not share one size, or an image's size disagrees with its camera, or a
            depth_gt map's shape disagrees with its image.
    """
    pycolmap = _pycolmap()
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"read_colmap: the scene folder {root} does not exist.", actual=str(root))
    img_root = root / images_dir
    if not img_root.is_dir():
        raise ConfigError(f"read_colmap: the image folder {img_root} does not exist.", actual=str(img_root))
    rec = pycolmap.Reconstruction(str(_sparse_dir(root)))
    if len(rec.images) == 0:
        raise ConfigError(f"read_colmap: the COLMAP model under {root} has no images.", actual=0)

    items = sorted(rec.images.items(), key=lambda kv: kv[1].name)
    names = [im.name for _, im in items]
    sizes, Ks, w2cs = set(), [], []
    for iid, im in items:
        cam = rec.cameras[im.camera_id]
        if cam.model.name not in PINHOLE_MODELS:
            raise ConfigError(
                f"read_colmap: image {im.name!r} uses camera model {cam.model.name}; "
                f"only {' / '.join(PINHOLE_MODELS)} "
                f"are supported: {_UNDISTORT_HINT}.",
                expected=PINHOLE_MODELS,
                actual=cam.model.name,
            )
        sizes.add((cam.width, cam.height))
        Ks.append(np.asarray(cam.calibration_matrix(), dtype=np.float64))
        w2c = np.eye(4)
        w2c[:3] = np.asarray(im.cam_from_world().matrix(), dtype=np.float64)
        w2cs.append(w2c)
    if len(sizes) != 1:
        raise ShapeError(
            f"read_colmap: the cameras of {root} have different image sizes {sorted(sizes)}; "
            "v2g batches one size. "
            "Undistort/resize them to a common size first.",
            actual=sorted(sizes),
        )
    ((model_w, model_h),) = sizes
    paths = [img_root / n for n in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise ConfigError(
            f"read_colmap: {len(missing)} image(s) named in the model are missing under {img_root}, "
            f"e.g. {missing[:3]}.",
            actual=missing,
        )
    file_h, file_w = _read_image(paths[0]).shape[:2]
    uniform = abs(model_w / file_w - model_h / file_h) <= 0.02 * model_w / file_w
    if (file_w, file_h) != (model_w, model_h) and not uniform:
        raise ShapeError(
            f"read_colmap: {paths[0]} is {file_w}x{file_h} but its camera is {model_w}x{model_h} "
            "(not a uniform resize); use the image folder that matches sparse/0.",
            expected=(model_w, model_h),
            actual=(file_w, file_h),
        )
    # Model resolution -> file resolution -> requested resolution; K and keypoints scale once, exactly.
    out_w, out_h = _target_size(file_w, file_h, downscale)
    sx, sy = out_w / model_w, out_h / model_h
    K = torch.tensor(np.stack(Ks), dtype=torch.float64)
    K[:, 0] *= sx
    K[:, 1] *= sy

    pids = sorted(rec.points3D)
    point_index = {pid: p for p, pid in enumerate(pids)}
    xyz = [rec.points3D[pid].xyz for pid in pids]
    rgb = [rec.points3D[pid].color for pid in pids]
    # Observations from the images' keypoints (one pass over the 2D points, much faster than per-track
    # lookups).
    tr_point, tr_image, tr_xy = [], [], []
    for i, (_, im) in enumerate(items):
        for p2 in im.points2D:
            if p2.has_point3D() and p2.point3D_id in point_index:
                tr_point.append(point_index[p2.point3D_id])
                tr_image.append(i)
                tr_xy.append(p2.xy)
    order = np.lexsort((np.asarray(tr_image, np.int64), np.asarray(tr_point, np.int64)))
    tr_point, tr_image = np.asarray(tr_point, np.int64)[order], np.asarray(tr_image, np.int64)[order]
    tr_xy = np.asarray(tr_xy, np.float64).reshape(-1, 2)[order]
    scene = SceneData(
        root=root,
        names=names,
        image_paths=paths,
        height=out_h,
        width=out_w,
        K=K.float(),
        w2c=torch.tensor(np.stack(w2cs), dtype=torch.float32),
        points=torch.tensor(np.asarray(xyz, dtype=np.float32).reshape(-1, 3)),
        point_colors=torch.tensor(np.asarray(rgb, dtype=np.float32).reshape(-1, 3) / 255.0),
        track_point=torch.tensor(tr_point, dtype=torch.long),
        track_image=torch.tensor(tr_image, dtype=torch.long),
        track_xy=torch.tensor(
            np.asarray(tr_xy, dtype=np.float64).reshape(-1, 2) * [sx, sy], dtype=torch.float32
        ),
        depth_gt=_read_depth_gt(root, names, (file_h, file_w), (out_h, out_w)),
        source_hw=(file_h, file_w),
    )
    if load_images:
        scene.images = torch.stack([scene.image(i) for i in range(len(names))])
    return scene


def _read_depth_gt(
    root: Path, names: Sequence[str], file_hw: tuple[int, int], out_hw: tuple[int, int]
) -> Tensor | None:
    folder = root / "depth_gt"
    if not folder.is_dir():
        return None
    maps = []
    for n in names:
        path = folder / f"{Path(n).stem}.npy"
        if not path.is_file():
            maps.append(np.zeros(out_hw, np.float32))
            continue
        d = np.load(path).astype(np.float32)
        if d.shape != file_hw:
            raise ShapeError(
                f"read_colmap: {path} has shape {d.shape}, expected {file_hw} (the size of image {n!r}).",
                expected=file_hw,
                actual=d.shape,
            )
        maps.append(resize_depth(d, out_hw))
    return torch.tensor(np.stack(maps))


def write_colmap(
    root: str | os.PathLike,
    names: Sequence[str],
    K: np.ndarray,
    w2c: np.ndarray,
    height: int,
    width: int,
    points: np.ndarray,
    colors: np.ndarray,
    tracks: Sequence[Sequence[tuple[int, np.ndarray]]],
    *,
    text: bool = False,
    model: str = "PINHOLE",
) -> Path:
    """Write a pinhole reconstruction to ``root/sparse/0`` with pycolmap (images themselves are not written).

    Args:
        root: the scene folder.
        names: N image names.
        K: (N, 3, 3) intrinsics in pixels (for ``SIMPLE_PINHOLE`` fx is used for both focal lengths).
        w2c: (N, 4, 4) world-to-camera, OpenCV axes.
        height: image height in pixels.
        width: image width in pixels.
        points: (P, 3) world points.
        colors: (P, 3) colours in [0, 1].
        tracks: per point, a list of (image index, keypoint xy (2,) in pixels, j + 0.5 convention).
        text: write ``.txt`` files instead of ``.bin``.
        model: ``"PINHOLE"`` or ``"SIMPLE_PINHOLE"``; any other COLMAP model name is written with its default
            parameters (for tests of the rejection path only).

    Returns:
        The path of the written ``sparse/0`` folder.
    """
    pycolmap = _pycolmap()
    from scipy.spatial.transform import Rotation  # scipy ships with scikit-image

    K, w2c = np.asarray(K, np.float64), np.asarray(w2c, np.float64)
    kps: list[list[np.ndarray]] = [[] for _ in names]
    refs: list[list[tuple[int, int]]] = []
    for track in tracks:
        refs.append([])
        for img, xy in track:
            refs[-1].append((int(img), len(kps[int(img)])))
            kps[int(img)].append(np.asarray(xy, np.float64))
    rec = pycolmap.Reconstruction()
    for i, name in enumerate(names):
        fx, fy, cx, cy = K[i, 0, 0], K[i, 1, 1], K[i, 0, 2], K[i, 1, 2]
        if model == "PINHOLE":
            cam = pycolmap.Camera(
                model=model, width=width, height=height, params=[fx, fy, cx, cy], camera_id=i + 1
            )
        elif model == "SIMPLE_PINHOLE":
            cam = pycolmap.Camera(
                model=model, width=width, height=height, params=[fx, cx, cy], camera_id=i + 1
            )
        else:
            model_id = getattr(pycolmap.CameraModelId, model)
            cam = pycolmap.Camera.create_from_model_id(i + 1, model_id, fx, width, height)
        rec.add_camera_with_trivial_rig(cam)
        quat = Rotation.from_matrix(w2c[i, :3, :3]).as_quat()  # x, y, z, w
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(quat), w2c[i, :3, 3])
        keypoints = np.asarray(kps[i], np.float64).reshape(-1, 2)
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=name, keypoints=keypoints, camera_id=i + 1, image_id=i + 1), pose
        )
    rgb = np.clip(np.round(np.asarray(colors) * 255.0), 0, 255).astype(np.uint8)
    for p, ref in enumerate(refs):
        track = pycolmap.Track()
        for img, k in ref:
            track.add_element(img + 1, k)
        rec.add_point3D(np.asarray(points[p], np.float64), track, rgb[p])
    out = Path(root) / "sparse" / "0"
    out.mkdir(parents=True, exist_ok=True)
    (rec.write_text if text else rec.write)(str(out))
    return out
