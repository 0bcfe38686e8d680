"""GSFixer-style host double (hosts.md 3.1-3.5): GenFusion's loop on graphdeco's dr_aa rasterizer.

Differences from genfusion_like: ``render`` returns the clamped image and the inverse depth without alpha; each round
restores clips of **49 frames** (ref -> 16 interpolated poses -> 17 path poses -> 16 interpolated poses -> ref, so
poses 15/16 and 32/33 coincide) at a **lower resolution than the cameras** (the CameraInfo keeps the full-resolution
K, width and height), frames 0 and 48 are the real reference image, and ``add_trainset(novel_views, repaired_rgb)``
gets ``repaired_rgb`` as [49, h, w, 3] (channels last, CPU) and stores all 49 frames.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch

import v2g

from . import genfusion_like as gl
from . import scene as sc
from .other_cameras import CameraInfo

render = sc.render_dr_aa
V2G = None  # the documented manual patch (docs/integration/gsfixer.md)
RegSet = gl.RegSet
Scene = gl.Scene
SampleCamera = gl.SampleCamera  # utils/camera_utils.py: the same class in both hosts


def interp_poses(a: torch.Tensor, b: torch.Tensor, count: int) -> list[torch.Tensor]:
    """count c2w poses from a to b (both included; linear centres, slerp-free small rotations via polar fix)."""
    out = []
    for t in np.linspace(0.0, 1.0, count):
        m = (1 - t) * a + t * b
        u, _, vh = torch.linalg.svd(m[:3, :3])
        m = m.clone()
        m[:3, :3] = u @ vh
        out.append(m)
    out[0], out[-1] = a.clone(), b.clone()
    return out


class OutpaintBase:
    """GSFixer's own base class (gsfixer/extrapolation/outpaint/base.py), not GenFusion's."""

    def __init__(self, scene: Scene, restorer: gl.OracleRestorer, args: object) -> None:
        self.scene, self.restorer, self.args = scene, restorer, args

    def add_trainset(self, novel_views: list[CameraInfo], repaired_rgb: torch.Tensor) -> None:
        self.scene.regset.populate(
            [{"cam_info": v, "image": repaired_rgb[i]} for i, v in enumerate(novel_views)]
        )
        if V2G is not None:
            V2G.capture(novel_views, repaired_rgb)


class OutpaintSparse(OutpaintBase):
    path = gl.OutpaintSparse.poses  # the same round path as GenFusion's double, cut into 17-pose pieces

    def run(self, i: int) -> None:
        a = self.args
        path = self.path(i)
        ref_item = self.scene.train_items[0]
        ref_c2w = torch.linalg.inv(torch.tensor(ref_item["cam_info"].w2c))
        K = torch.tensor(ref_item["cam_info"].K)
        for idx in gl.generate_overlapping_indices(len(path), 17, a.overlap)[: a.clips_per_round]:
            middle = [path.c2w[j] for j in idx]
            c2ws = interp_poses(ref_c2w, middle[0], 16) + middle + interp_poses(middle[-1], ref_c2w, 16)
            assert len(c2ws) == 49
            cams = v2g.Cameras.from_c2w(K.expand(49, 3, 3).clone(), torch.stack(c2ws), a.height, a.width)
            novel_views = [
                CameraInfo(j, j, K.numpy(), cams.w2c[j].numpy(), "", "", a.width, a.height) for j in range(49)
            ]
            frames = self.restorer(cams)  # at the restorer's size (the video model's)
            ref = self.restorer.reference(cams[[0, 48]])
            frames[0], frames[48] = ref[0], ref[1]
            self.add_trainset(novel_views, frames.permute(0, 2, 3, 1).cpu())


class TrainManager(gl.TrainManager):
    outpaint_cls = OutpaintSparse
    outpainters: ClassVar[dict[str, type]] = {"sparse": OutpaintSparse}  # GSFixer's crop/rotation cannot run
