"""The evaluated views of a scene and the renders of a model at them, both in the dataset's own frame."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

import v2g.eval as ve
from v2g.errors import ConfigError

from ..data.scene import SceneData

__all__ = ["EvalScene", "ViewRenders", "evaluate_views", "render_views"]


@dataclass
class ViewRenders:
    """Renders of the evaluated views, in the dataset's frame.

    Attributes:
        rgb: (V, 3, H, W) in [0, 1] (clamped).
        depth: (V, 1, H, W) camera z in dataset units.
        alpha: (V, 1, H, W) rendered opacity.
    """

    rgb: Tensor
    depth: Tensor
    alpha: Tensor


@dataclass
class EvalScene:
    """The test views of a scene and its SfM tracks, in the dataset's own frame.

    Attributes:
        names: V image names of the evaluated views.
        indices: V image indices into the scene.
        images: (V, 3, H, W) ground-truth images in [0, 1].
        K: (V, 3, 3) intrinsics in pixels at H x W.
        w2c: (V, 4, 4) world-to-camera (dataset frame, OpenCV).
        points: (P, 3) SfM points (dataset frame).
        visible: (V, P) bool, point observed in the view (SfM tracks).
        depth_gt: (V, 1, H, W) ground-truth z in dataset units (0 = none), or None.
        track_point, track_image, track_xy: the scene's flat track table (image indices of the whole scene).
        pairs: reprojection pairs (source, target) as positions into the V views.
    """

    names: list[str]
    indices: list[int]
    images: Tensor
    K: Tensor
    w2c: Tensor
    points: Tensor
    visible: Tensor
    depth_gt: Tensor | None
    track_point: Tensor
    track_image: Tensor
    track_xy: Tensor
    pairs: list[tuple[int, int]]

    @property
    def height(self) -> int:
        return int(self.images.shape[-2])

    @property
    def width(self) -> int:
        return int(self.images.shape[-1])

    @classmethod
    def from_scene(cls, scene: SceneData, indices: Sequence[int]) -> EvalScene:
        """Collect the views ``indices`` of ``scene`` (normalised or not) in the dataset's frame.

        Raises:
            ConfigError: no views given.
        """
        idx = [int(i) for i in indices]
        if not idx:
            raise ConfigError("EvalScene.from_scene: expected at least one view index, got none.", actual=idx)
        norm = scene.normalization
        w2c = scene.w2c[idx].double()
        points = scene.points.double()
        depth_gt = None if scene.depth_gt is None else scene.depth_gt[idx].double()[:, None]
        if norm is not None:
            w2c, points = norm.w2c_to_dataset(w2c), norm.points_to_dataset(points)
            depth_gt = None if depth_gt is None else norm.depth_to_dataset(depth_gt)
        visible = ve.track_visibility(scene.track_point, scene.track_image, points.shape[0], idx)
        pairs = _pairs_by_shared_tracks(visible)
        return cls(
            names=[scene.names[i] for i in idx],
            indices=idx,
            images=torch.stack([scene.image(i) for i in idx]),
            K=scene.K[idx].double(),
            w2c=w2c,
            points=points,
            visible=visible,
            depth_gt=depth_gt,
            track_point=scene.track_point,
            track_image=scene.track_image,
            track_xy=scene.track_xy,
            pairs=pairs,
        )


def _pairs_by_shared_tracks(visible: Tensor) -> list[tuple[int, int]]:
    """Each view paired with the other view sharing the most tracks (lowest index on ties); none for V = 1."""
    v = visible.shape[0]
    if v < 2:
        return []
    shared = visible.double() @ visible.double().T
    shared.fill_diagonal_(-1.0)
    return [(a, int(torch.argmax(shared[a]))) for a in range(v)]


@torch.no_grad()
def render_views(trainer: Any, scene: SceneData, indices: Sequence[int]) -> ViewRenders:
    """Render the views ``indices`` of ``scene`` (the run's normalised scene) with a trainer's Gaussians.

    Args:
        trainer: a :class:`~.trainer.SceneTrainer` (or anything with its ``render_chunked``).
        scene: the scene in the frame the Gaussians live in.
        indices: image indices.

    Returns:
        :class:`ViewRenders` on the CPU with depth in dataset units.
    """
    idx = [int(i) for i in indices]
    out = trainer.render_chunked(scene.K[idx].float(), scene.w2c[idx].float(), scene.width, scene.height)
    depth = out.depth.double().cpu()
    if scene.normalization is not None:
        depth = scene.normalization.depth_to_dataset(depth)
    return ViewRenders(out.rgb.clamp(0, 1).float().cpu(), depth, out.alpha.double().cpu())


@torch.no_grad()
def evaluate_views(trainer: Any, scene: SceneData, indices: Sequence[int]) -> dict[str, float]:
    """The test-view scores a training run reports (``metrics.json`` of ``train``, the demo's table).

    The same measures as ``eval`` and ``bench``, from :mod:`v2g.eval`: PSNR and SSIM (valid padding) of the renders
    clamped to [0, 1], averaged over views; the dense depth AbsRel against ``depth_gt`` over every pixel with a
    ground truth where the render is opaque (alpha > 0.05) and its depth valid, pooled over views (no nearest-85 %
    cut); ``depth_coverage`` is the fraction of ground-truth pixels that passed. The depth keys are absent when the
    scene has no ``depth_gt``.

    Returns:
        ``{"psnr", "ssim", "views"[, "depth_abs_rel", "depth_coverage"]}``.
    """
    idx = [int(i) for i in indices]
    r = render_views(trainer, scene, idx)
    gt = torch.stack([scene.image(i) for i in idx]).to(r.rgb)
    res = {
        "psnr": float(ve.psnr(r.rgb, gt).mean()),
        "ssim": float(ve.ssim(r.rgb, gt).mean()),
        "views": float(len(idx)),
    }
    if scene.depth_gt is not None:
        d_gt = scene.depth_gt[idx].double()[:, None]
        if scene.normalization is not None:
            d_gt = scene.normalization.depth_to_dataset(d_gt)
        samples = ve.dense_depth_samples(d_gt, r.depth, r.alpha)
        if bool(samples.valid.any()):
            res["depth_abs_rel"] = ve.pooled_depth_metrics({"run": [samples]}, keep_fraction=1.0)["run"][
                "abs_rel"
            ]
        has_gt = torch.isfinite(d_gt) & (d_gt > 0)
        res["depth_coverage"] = float(samples.valid.sum()) / max(int(has_gt.sum()), 1)
    return res
