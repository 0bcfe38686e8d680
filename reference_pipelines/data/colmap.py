"""Read (and write) scenes in the standard COLMAP layout with pycolmap 4.x.

Layout read by :func:`read_colmap`::

    ROOT/images/<name>        the photographs (any format OpenCV reads); ``images_dir`` picks another folder
    ROOT/sparse/0/            cameras, images, points3D (``.bin`` or ``.txt``; pycolmap reads both; binary
                              files are checked record by record first, see :mod:`.colmap_files`)
    ROOT/depth_gt/<stem>.npy  optional ground-truth camera z-depth, float (H, W) in the model's units at the
                              images' resolution, 0 = no value; for evaluation only (see :mod:`.depth`)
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
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from v2g.errors import ConfigError, MissingDependencyError, ShapeError

from .colmap_files import check_binary_model, find_model_dir
from .depth import read_depth_gt
from .images import read_image
from .scene import SceneData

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


MIN_SIDE = 8  # the smallest loaded image side: below it no patch-based metric or flow estimator has room


def _target_size(width: int, height: int, downscale: float) -> tuple[int, int]:
    if not (downscale >= 1.0 and np.isfinite(downscale)):
        raise ConfigError(
            f"read_colmap: expected a finite downscale >= 1, got {downscale}.",
            expected=">= 1",
            actual=downscale,
        )
    out_w, out_h = round(width / downscale), round(height / downscale)
    if min(out_w, out_h) < MIN_SIDE:
        raise ConfigError(
            f"read_colmap: downscale {downscale:g} turns the {width}x{height} images into {out_w}x{out_h}; "
            f"the smaller side must keep at least {MIN_SIDE} pixels, so use a downscale of at most "
            f"{min(width, height) / MIN_SIDE:.4g}.",
            expected=f"<= {min(width, height) / MIN_SIDE:.4g}",
            actual=downscale,
        )
    return out_w, out_h


def _read_model(pycolmap, root: Path):
    """The pycolmap reconstruction of ``root``'s model, its files checked first (see :mod:`.colmap_files`)."""
    model_dir, ext = find_model_dir(root)
    if ext == "bin":
        check_binary_model(model_dir)
    try:
        return pycolmap.Reconstruction(str(model_dir))
    except (ValueError, IndexError, RuntimeError, OSError) as e:
        raise ConfigError(
            f"read_colmap: pycolmap cannot read the model in {model_dir} ({str(e).splitlines()[0][:200]}); "
            "re-export it with `colmap model_converter` or copy it again.",
            actual=str(model_dir),
        ) from e


def _finite_points(rec) -> tuple[list[int], dict[int, int]]:
    """Point ids with finite coordinates (sorted) and their indices; warns once when points are dropped."""
    pids = sorted(rec.points3D)
    keep = [pid for pid in pids if np.isfinite(np.asarray(rec.points3D[pid].xyz, np.float64)).all()]
    if len(keep) < len(pids):
        warnings.warn(
            f"read_colmap: removed {len(pids) - len(keep)} of {len(pids)} SfM points with non-finite "
            "coordinates (and their observations); re-run the bundle adjustment to get them back.",
            stacklevel=3,
        )
    return keep, {pid: p for p, pid in enumerate(keep)}


def read_colmap(
    root: str | os.PathLike,
    *,
    downscale: float = 1.0,
    images_dir: str = "images",
    load_images: bool = True,
    depth_scale: float | None = None,
) -> SceneData:
    """Read a COLMAP scene (images, pinhole cameras, poses, SfM points with tracks, optional ``depth_gt``).

    Images are ordered by name; an image's index is its position in that order (tracks and splits use it).

    Args:
        root: the scene folder holding ``images/`` and ``sparse/0``.
        downscale: divide the resolution by this factor (>= 1); the new size is ``round(W / downscale)`` x
            ``round(H / downscale)`` and K, keypoints and depth_gt follow exactly (see the module docstring).
            Images are resized with ``cv2.INTER_AREA``; depth_gt as documented in :func:`.depth.resize_depth`.
        images_dir: the image folder under ``root`` (e.g. ``"images_4"`` for pre-shrunk 3DGS datasets; the
            model's camera size is then rescaled to the files' size, which must match up to rounding).
        load_images: load all images now into ``SceneData.images``; False keeps them on disk
            (``SceneData.image(i)`` loads one).
        depth_scale: scene units per stored ``depth_gt`` unit (the CLI's ``--depth-scale``); required when the
            maps hold integers (e.g. 0.001 for millimetres in a metre scene), and applied to float maps too
            (see :mod:`.depth`).

    Returns:
        A :class:`SceneData` in the dataset's own world frame.

    Warns:
        UserWarning: once when images were converted (grayscale, RGBA, 16-bit; :mod:`.images`), once when SfM
            points with non-finite coordinates were removed.

    Raises:
        ConfigError: a folder or image file is missing or unreadable, a model file is missing or damaged, a
            camera model is not pinhole, a camera or pose is not finite, the model has no images,
            ``downscale < 1`` or so large that an image side drops below 8 pixels, or a depth_gt map is
            unusable (:func:`.depth.read_depth_gt`).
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
    rec = _read_model(pycolmap, root)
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
        if not (
            np.isfinite(Ks[-1]).all() and np.isfinite(w2c).all() and Ks[-1][0, 0] > 0 and Ks[-1][1, 1] > 0
        ):
            raise ConfigError(
                f"read_colmap: image {im.name!r} has a non-finite pose or a non-finite / non-positive focal "
                f"length in {root / 'sparse'}; remove the image from the model or re-run the bundle "
                "adjustment.",
                actual=im.name,
            )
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
    file_h, file_w = read_image(paths[0])[0].shape[:2]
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

    pids, point_index = _finite_points(rec)
    xyz = [rec.points3D[pid].xyz for pid in pids]
    rgb = [rec.points3D[pid].color for pid in pids]
    # Observations from the images' keypoints (one pass over the 2D points, much faster than per-track
    # lookups).
    tr_point, tr_image, tr_xy = [], [], []
    for i, (_, im) in enumerate(items):
        for p2 in im.get_observation_points2D():
            if p2.point3D_id in point_index:
                tr_point.append(point_index[p2.point3D_id])
                tr_image.append(i)
                tr_xy.append(p2.xy)
    # One finiteness test over all keypoints: per keypoint it cost more than reading the whole model.
    xy_all = np.asarray(tr_xy, np.float64).reshape(-1, 2)
    finite = np.isfinite(xy_all).all(axis=1)
    point_all, image_all = np.asarray(tr_point, np.int64)[finite], np.asarray(tr_image, np.int64)[finite]
    order = np.lexsort((image_all, point_all))
    tr_point, tr_image, tr_xy = point_all[order], image_all[order], xy_all[finite][order]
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
        depth_gt=read_depth_gt(root, names, (file_h, file_w), (out_h, out_w), depth_scale=depth_scale),
        source_hw=(file_h, file_w),
    )
    if load_images:
        scene.load_images()
    return scene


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
