"""The in-memory scene: images, pinhole cameras, SfM points with tracks, optional ground-truth depth.

Convention:
    - ``w2c`` (N, 4, 4) world-to-camera, OpenCV axes, in the dataset's own frame (the frame of its
      ``sparse/0``) unless a :class:`SceneNormalization` was applied, which records how to map back.
    - ``K`` (N, 3, 3) in pixels for ``height`` x ``width``; pixel index j has its centre at j + 0.5.
    - ``images`` (N, 3, H, W) float32 in [0, 1]; ``depth_gt`` (N, H, W) float32 camera z-depth, 0 = no value.
    - Tracks are stored flat: observation m says that point ``track_point[m]`` was seen in image
      ``track_image[m]`` at keypoint ``track_xy[m]`` (pixels, j + 0.5 convention, at the loaded resolution).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor

import v2g
from v2g.errors import ConfigError, ShapeError

from .depth import resize_depth
from .images import conversion_warning, read_image

__all__ = ["SceneData", "SceneNormalization", "normalize_scene", "resize_depth"]


@dataclass
class SceneData:
    """A loaded scene (see the module docstring for conventions).

    Attributes:
        root: the scene folder.
        names: N image names (sorted); the index of a name is its image index.
        image_paths: N paths of the image files.
        height: loaded image height H in pixels.
        width: loaded image width W in pixels.
        K: (N, 3, 3) float32 intrinsics at H x W.
        w2c: (N, 4, 4) float32 world-to-camera.
        points: (P, 3) float32 SfM points.
        point_colors: (P, 3) float32 colours in [0, 1].
        track_point: (M,) long point index of each observation.
        track_image: (M,) long image index of each observation.
        track_xy: (M, 2) float32 keypoint of each observation in pixels.
        depth_gt: (N, H, W) float32 ground-truth z-depth (0 = none) or None when the scene has no
            ``depth_gt/``.
        images: (N, 3, H, W) float32 in [0, 1], or None when loaded lazily (use :meth:`image`).
        normalization: the transform applied to the dataset's frame, or None (the dataset's own frame).
        source_hw: (H, W) of the image files on disk; every file must have it (checked when an image is read).
        conversions: the image conversions (:mod:`.images`) already reported for this scene.
    """

    root: Path
    names: list[str]
    image_paths: list[Path]
    height: int
    width: int
    K: Tensor
    w2c: Tensor
    points: Tensor
    point_colors: Tensor
    track_point: Tensor
    track_image: Tensor
    track_xy: Tensor
    depth_gt: Tensor | None = None
    images: Tensor | None = None
    normalization: SceneNormalization | None = None
    source_hw: tuple[int, int] | None = None
    conversions: set[str] = field(default_factory=set, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """The image index of ``name``.

        Raises:
            ConfigError: ``name`` is not an image of the scene.
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise ConfigError(
                f"SceneData.index: {name!r} is not an image of {self.root} (e.g. {self.names[:3]}).",
                actual=name,
            ) from None

    def image(self, i: int) -> Tensor:
        """Image ``i`` as (3, H, W) float32 in [0, 1] (from memory when loaded, else read and resized now).

        Warns once per scene and kind of conversion (grayscale, RGBA, 16-bit; see :mod:`.images`).

        Raises:
            ConfigError: the file cannot be read.
            ShapeError: the file's size differs from ``source_hw`` (the other images' size).
        """
        if self.images is not None:
            return self.images[i]
        img, notes = self._read(i)
        new = [n for n in notes if n not in self.conversions]
        if new:
            self.conversions.update(new)
            warnings.warn(conversion_warning(dict.fromkeys(new, 1), [self.image_paths[i]], 1), stacklevel=2)
        return img

    def load_images(self) -> None:
        """Read every image into :attr:`images`, with one warning listing the conversions made (if any)."""
        counts: dict[str, int] = {}
        examples: list[Path] = []
        imgs = []
        for i in range(len(self.names)):
            img, notes = self._read(i)
            imgs.append(img)
            for n in notes:
                counts[n] = counts.get(n, 0) + 1
            if notes and len(examples) < 2:
                examples.append(self.image_paths[i])
        if counts:
            self.conversions.update(counts)
            warnings.warn(conversion_warning(counts, examples, len(imgs)), stacklevel=2)
        self.images = torch.stack(imgs)

    def _read(self, i: int) -> tuple[Tensor, tuple[str, ...]]:
        img, notes = read_image(self.image_paths[i])
        if self.source_hw is not None and img.shape[:2] != tuple(self.source_hw):
            raise ShapeError(
                f"SceneData.image: {self.image_paths[i]} is {img.shape[1]}x{img.shape[0]}, "
                "but the scene's images are "
                f"{self.source_hw[1]}x{self.source_hw[0]}; all images of a scene must share one size.",
                expected=tuple(self.source_hw),
                actual=img.shape[:2],
            )
        if img.shape[:2] != (self.height, self.width):
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))), notes

    def cameras(self, indices: Any = None) -> v2g.Cameras:
        """The cameras of ``indices`` (all when None) as ``v2g.Cameras``."""
        idx = slice(None) if indices is None else torch.as_tensor(indices, dtype=torch.long)
        return v2g.Cameras(self.K[idx], self.w2c[idx], self.height, self.width)

    def tracks(self, p: int) -> list[tuple[int, Tensor]]:
        """Point ``p``'s track: a list of (image index, keypoint xy (2,) in pixels)."""
        sel = torch.nonzero(self.track_point == p).flatten()
        return [(int(self.track_image[m]), self.track_xy[m]) for m in sel]

    def num_views_per_point(self, image_indices: Any = None) -> Tensor:
        """(P,) long: per point, the number of distinct images among ``image_indices`` (all when None) that
        observe it."""
        P, N = self.points.shape[0], len(self.names)
        seen = torch.zeros(P, N, dtype=torch.bool)
        seen[self.track_point, self.track_image] = True
        if image_indices is not None:
            seen = seen[:, torch.as_tensor(image_indices, dtype=torch.long)]
        return seen.sum(1)

    def camera_centers(self) -> Tensor:
        """(N, 3) camera centres in world coordinates, ``-R^T t``."""
        R, t = self.w2c[:, :3, :3], self.w2c[:, :3, 3]
        return -(R.transpose(1, 2) @ t[:, :, None])[..., 0]


@dataclass(frozen=True)
class SceneNormalization:
    """A similarity ``X_norm = scale * (X_dataset - center)`` applied to a scene, with its inverse.

    Poses map as ``w2c_norm = w2c_dataset @ S^-1`` followed by scaling the translation, i.e. camera z-depths
    scale by ``scale``; intrinsics do not change.

    Attributes:
        center: (3,) the dataset-frame point that becomes the origin.
        scale: the factor applied to lengths (normalised length = scale * dataset length).
    """

    center: tuple[float, float, float]
    scale: float

    def points_to_dataset(self, x: Tensor) -> Tensor:
        """(..., 3) normalised points -> dataset frame."""
        return x / self.scale + torch.tensor(self.center, dtype=x.dtype, device=x.device)

    def points_from_dataset(self, x: Tensor) -> Tensor:
        """(..., 3) dataset-frame points -> normalised frame."""
        return (x - torch.tensor(self.center, dtype=x.dtype, device=x.device)) * self.scale

    def w2c_to_dataset(self, w2c: Tensor) -> Tensor:
        """(..., 4, 4) normalised-frame world-to-camera -> dataset frame (rotation kept, centre mapped)."""
        out = w2c.clone()
        c = torch.tensor(self.center, dtype=w2c.dtype, device=w2c.device)
        out[..., :3, 3] = w2c[..., :3, 3] / self.scale - (w2c[..., :3, :3] @ c)
        return out

    def w2c_from_dataset(self, w2c: Tensor) -> Tensor:
        """(..., 4, 4) dataset-frame world-to-camera -> normalised frame."""
        out = w2c.clone()
        c = torch.tensor(self.center, dtype=w2c.dtype, device=w2c.device)
        out[..., :3, 3] = (w2c[..., :3, 3] + w2c[..., :3, :3] @ c) * self.scale
        return out

    def depth_to_dataset(self, depth: Tensor) -> Tensor:
        """Normalised-frame z-depth -> dataset units (0 stays 0)."""
        return depth / self.scale

    def state_dict(self) -> dict[str, Any]:
        return {"center": list(self.center), "scale": self.scale}

    @classmethod
    def from_state_dict(cls, sd: dict[str, Any]) -> SceneNormalization:
        return cls(tuple(float(v) for v in sd["center"]), float(sd["scale"]))  # type: ignore[arg-type]


def normalize_scene(scene: SceneData, *, radius: float = 1.0, indices: Any = None) -> SceneData:
    """A copy of ``scene`` moved and scaled so that the cameras of ``indices`` are centred at the origin.

    ``indices`` defaults to all cameras (pass the training views for sparse-view honesty); after scaling their
    farthest centre lies at ``radius``.

    The returned scene's ``normalization`` records the transform (composed with any earlier one), so outputs
    and oracles can be mapped back to the dataset's own frame with :class:`SceneNormalization`'s
    ``*_to_dataset``.

    Raises:
        ConfigError: ``radius <= 0``.
    """
    if not radius > 0:
        raise ConfigError(f"normalize_scene: expected radius > 0, got {radius}.", actual=radius)
    centres = scene.camera_centers().double()
    if indices is not None:
        centres = centres[torch.as_tensor(indices, dtype=torch.long)]
    c = centres.mean(0)
    spread = float((centres - c).norm(dim=1).max())
    s = radius / spread if spread > 0 else 1.0
    step = SceneNormalization(tuple(float(v) for v in c), s)  # type: ignore[arg-type]
    prev = scene.normalization
    if prev is None:
        total = step
    else:  # X_n2 = s2 (s1 (X - c1) - c2) = s1 s2 (X - (c1 + c2 / s1))
        total = SceneNormalization(
            tuple(prev.center[k] + step.center[k] / prev.scale for k in range(3)),  # type: ignore[arg-type]
            prev.scale * s,
        )
    depth_gt = None if scene.depth_gt is None else scene.depth_gt * s
    return replace(
        scene,
        w2c=step.w2c_from_dataset(scene.w2c.double()).float(),
        points=step.points_from_dataset(scene.points.double()).float(),
        depth_gt=depth_gt,
        normalization=total,
    )
