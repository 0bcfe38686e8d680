"""GenFusion-style host double (hosts.md 2.1-2.5), built from the documented loop structure, not from host code.

``TrainManager.run_with_repair`` alternates ``train(start, end)`` (iterations ``start + 1 .. end``) with
``scene.regset.clear()`` and the outpainter of ``args.outpaint_type`` (``sparse`` or ``rotation``); ``run`` restores
overlapping 16-frame clips along a path and hands each to ``add_trainset(novel_views, repaired_rgb [3, T, H, W],
repaired_depth, start_add_index)``, which skips the overlap frames and feeds a shuffled ``RegSet``.
``OutpaintRotation`` has its **own** ``add_trainset`` (GenFusion's rotation.py L203 overrides the base method) and
restores one clip per round. One iteration: main-view L1 + (after ``start_diffusion_iter``, while the diffusion
window is open) ``reg_weight(it) * L1`` on one random pseudo-view, then exactly one ``total_loss.backward()`` and the
Adam step. ``train`` looks ``render`` up in its module at call time, as a ``from ... import render`` does.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

import v2g

from . import scene as sc
from .graphdeco import camera_from_w2c_K
from .other_cameras import CameraInfo

render = sc.render_2dgs
V2G = None  # the documented manual patch (docs/integration/genfusion.md): set to an adapter, None = unpatched


def _patch(obj: object) -> Any:
    return sys.modules[type(obj).__module__].V2G


def generate_overlapping_indices(count: int, num_frames: int, overlap: int) -> list[list[int]]:
    """Clips of num_frames poses overlapping by ``overlap``; the last clip is aligned to the end."""
    starts = list(range(0, max(count - num_frames, 0) + 1, num_frames - overlap))
    if starts[-1] + num_frames < count:
        starts.append(count - num_frames)
    return [list(range(s, s + num_frames)) for s in starts]


def info_from(cams: v2g.Cameras, i: int, *, tensor_size: bool = True) -> CameraInfo:
    K = cams.K[i].numpy().copy()
    w2c = cams.w2c[i].numpy().copy()
    size = (torch.tensor(cams.width), torch.tensor(cams.height)) if tensor_size else (cams.width, cams.height)
    return CameraInfo(i, i, K, w2c, f"view{i}", "", *size)


def cameras_of(infos: list[CameraInfo]) -> v2g.Cameras:
    """The host's own reading of CameraInfo (fields as they are), for the oracle restorer."""
    K = torch.tensor(np.stack([v.K for v in infos]))
    w2c = torch.tensor(np.stack([v.w2c for v in infos]))
    return v2g.Cameras(K, w2c, int(infos[0].height), int(infos[0].width))


def SampleCamera(cam_info: CameraInfo) -> Any:
    """``SampleCamera(cam_info)``: a graphdeco camera from (w2c, K) with the shifted projection."""
    return camera_from_w2c_K(
        np.asarray(cam_info.w2c), np.asarray(cam_info.K), int(cam_info.width), int(cam_info.height)
    )


class RegSet:
    """Flat pseudo-view store, reshuffled on every populate (the clip and frame order are lost)."""

    def __init__(self, seed: int = 0) -> None:
        self.data: list[dict[str, Any]] = []
        self._order: list[int] = []
        self._pos = 0
        self._generator = torch.Generator().manual_seed(seed)

    def populate(self, items: list[dict[str, Any]]) -> None:
        self.data += items
        self._order = torch.randperm(len(self.data), generator=self._generator).tolist()
        self._pos = 0

    def clear(self) -> None:
        self.data, self._order, self._pos = [], [], 0

    def __len__(self) -> int:
        return len(self.data)

    def __next__(self) -> dict[str, Any]:
        if self._pos >= len(self._order):
            self._order = torch.randperm(len(self.data), generator=self._generator).tolist()
            self._pos = 0
        item = self.data[self._order[self._pos]]
        self._pos += 1
        return item


@dataclass
class Scene:
    gaussians: sc.GaussianModel
    train_items: list[dict[str, Any]]
    regset: RegSet = field(default_factory=RegSet)
    _next: int = 0

    def getTrainInstant(self) -> dict[str, Any]:
        item = self.train_items[self._next % len(self.train_items)]
        self._next += 1
        return item


class OracleRestorer:
    """Stand-in for the video model: ground-truth frames at the clip's cameras, blurred (a restoration artefact);
    every frame it returns is registered with the oracle teacher (true camera, true depth)."""

    def __init__(
        self,
        truth: sc.Splats,
        teacher: sc.OracleTeacher,
        *,
        size: tuple[int, int] | None = None,
        sigma: float = 1.2,
    ) -> None:
        self.truth, self.teacher, self.size, self.sigma = truth, teacher, size, sigma
        self.clips = 0

    def __call__(self, cams: v2g.Cameras) -> torch.Tensor:
        """(T, 3, h, w) restored frames for T cameras (at ``size`` when given, else the cameras' own)."""
        if self.size is not None:
            cams = cams.resize(*self.size)
        rgb, depth, _ = sc.render_truth(self.truth, cams)
        frames = sc.blur(rgb, self.sigma).clamp(0, 1)
        self.teacher.register(frames, cams, depth)
        self.clips += 1
        return frames

    def register_resized(self, frames: torch.Tensor, cams: v2g.Cameras) -> None:
        """Registers ``frames`` resized (bilinear, align_corners=False) to ``cams``' size, as a host that resizes the
        restored clip hands it on, with the true depth at that size."""
        resized = F.interpolate(
            frames.float(), size=(cams.height, cams.width), mode="bilinear", align_corners=False
        )
        _, depth, _ = sc.render_truth(self.truth, cams)
        self.teacher.register(resized.clamp(0, 1), cams, depth)

    def reference(self, cams: v2g.Cameras) -> torch.Tensor:
        """The real (sharp) training image at a reference camera, at the restorer's size; registered too."""
        if self.size is not None:
            cams = cams.resize(*self.size)
        rgb, depth, _ = sc.render_truth(self.truth, cams)
        self.teacher.register(rgb, cams, depth)
        return rgb


class OutpaintBase:
    def __init__(self, scene: Scene, restorer: OracleRestorer, args: Any) -> None:
        self.scene, self.restorer, self.args = scene, restorer, args

    def add_trainset(
        self,
        novel_views: list[CameraInfo],
        repaired_rgb: torch.Tensor,
        repaired_depth: torch.Tensor,
        start_add_index: int,
    ) -> None:
        items = []
        for i in range(start_add_index, repaired_rgb.shape[1]):
            items.append(
                {
                    "cam_info": novel_views[i],
                    "image": repaired_rgb[:, i].permute(1, 2, 0).float().cpu(),
                    "mono_depth": repaired_depth[:, i].permute(1, 2, 0).float().cpu(),
                }
            )
        self.scene.regset.populate(items)
        if _patch(self) is not None:  # manual patch, line 1 of 3
            _patch(self).capture(novel_views, repaired_rgb)


class OutpaintSparse(OutpaintBase):
    def poses(self, i: int) -> v2g.Cameras:
        """The round's path: a sweep whose height varies with the round (GenFusion's ellipse, flattened)."""
        a = self.args
        xs = np.linspace(-a.path_extent, a.path_extent, a.path_poses).tolist()
        return sc.look_cameras(xs, a.height, a.width, z=-0.3 + 0.15 * i, cx_shift=a.cx_shift)

    def run(self, i: int) -> None:
        cams = self.poses(i)
        clips = generate_overlapping_indices(len(cams), self.args.num_frames, self.args.overlap)
        for k, idx in enumerate(clips):
            novel_views = [info_from(cams, j) for j in idx]
            frames = self.restorer(cameras_of(novel_views))
            rgb = frames.permute(1, 0, 2, 3)
            self.add_trainset(novel_views, rgb, torch.ones_like(rgb[:1]), 0 if k == 0 else self.args.overlap)


class OutpaintRotation(OutpaintBase):
    """One clip per round along a turn; its own copy of ``add_trainset`` (the host's rotation mode overrides it)."""

    poses = OutpaintSparse.poses

    def add_trainset(
        self,
        novel_views: list[CameraInfo],
        repaired_rgb: torch.Tensor,
        repaired_depth: torch.Tensor,
        start_add_index: int,
    ) -> None:
        items = []
        for i in range(start_add_index, len(novel_views)):
            items.append(
                {
                    "cam_info": novel_views[i],
                    "image": repaired_rgb[:, i].permute(1, 2, 0).float().cpu(),
                    "mono_depth": repaired_depth[:, i].permute(1, 2, 0).float().cpu(),
                }
            )
        self.scene.regset.populate(items)
        if _patch(self) is not None:  # manual patch, the same line as in OutpaintBase.add_trainset
            _patch(self).capture(novel_views, repaired_rgb)

    def run(self, i: int) -> None:
        cams = self.poses(i)
        idx = list(range(self.args.num_frames))
        novel_views = [info_from(cams, j) for j in idx]
        rgb = self.restorer(cameras_of(novel_views)).permute(1, 0, 2, 3)
        self.add_trainset(novel_views, rgb, torch.ones_like(rgb[:1]), start_add_index=0)


OUTPAINTERS = {"sparse": OutpaintSparse, "rotation": OutpaintRotation}


class TrainManager:
    outpaint_cls: Callable[..., OutpaintBase] = OutpaintSparse
    outpainters: dict[str, Callable[..., OutpaintBase]] = OUTPAINTERS  # by args.outpaint_type

    def __init__(self, scene: Scene, args: Any, restorer: OracleRestorer) -> None:
        self.scene, self.args, self.restorer = scene, args, restorer
        self.pipe = object()
        self.background = torch.zeros(3)
        self.backward_calls = 0

    def _render(self) -> Callable[..., Any]:
        return sys.modules[type(self).__module__].render  # the module-global name, looked up at call time

    def reg_loss(self, reg_image: torch.Tensor, reg_gt: torch.Tensor) -> torch.Tensor:
        return (reg_image - reg_gt).abs().mean()

    def train(self, start: int, end: int) -> None:
        a, gaussians = self.args, self.scene.gaussians
        if _patch(self) is not None:  # manual patch: the render context, once
            _patch(self).remember(self._render(), gaussians, self.pipe, self.background)
        for iteration in range(start + 1, end + 1):
            viewpoint = self.scene.getTrainInstant()
            cam = SampleCamera(viewpoint["cam_info"])
            render_pkg = self._render()(cam, gaussians, self.pipe, self.background)
            gt_image = viewpoint["image"].permute(2, 0, 1)
            loss = (render_pkg["render"] - gt_image).abs().mean()
            total_loss = loss
            if a.start_diffusion_iter < iteration < a.diffusion_until and len(self.scene.regset) > 0:
                reg_data = next(self.scene.regset)
                reg_gt = reg_data["image"].permute(2, 0, 1)
                reg_pkg = self._render()(
                    SampleCamera(reg_data["cam_info"]), gaussians, self.pipe, self.background
                )
                reg_image = F.interpolate(reg_pkg["render"][None], size=reg_gt.shape[1:], mode="bilinear")[0]
                progress = (iteration - a.start_diffusion_iter) / (a.diffusion_until - a.start_diffusion_iter)
                total_loss = total_loss + a.lambda_reg * math.sin(progress * math.pi) * self.reg_loss(
                    reg_image, reg_gt
                )
            if _patch(self) is not None:  # manual patch, line 2 of 3: just before the one backward()
                total_loss = total_loss + _patch(self).loss(total_loss, iteration=iteration)
            total_loss.backward()
            self.backward_calls += 1
            gaussians.optimizer.step()
            gaussians.optimizer.zero_grad(set_to_none=True)

    def run_with_repair(self) -> None:
        a = self.args
        steps = [0] + list(range(a.start_diffusion_iter, a.diffusion_until + 1, a.diffusion_every))
        for i in range(len(steps) - 1):
            self.train(steps[i], min(steps[i + 1], a.iterations))
            if steps[i + 1] >= a.iterations:
                break
            self.scene.regset.clear()
            if _patch(self) is not None:  # manual patch, line 3 of 3
                _patch(self).pseudo_views_reset()
            outpaint_cls = self.outpainters.get(getattr(a, "outpaint_type", ""), self.outpaint_cls)
            outpaint_cls(self.scene, self.restorer, a).run(i)
