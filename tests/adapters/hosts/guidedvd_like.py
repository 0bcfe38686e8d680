"""guidedvd-style ViewCrafter host double (hosts.md 4.2), from the documented loop structure only.

``training(...)`` is one monolithic function: every ``guidance_vd_iter`` iterations it asks
``ViewCrafterWrapper.preprocess_video_diffusion(which_train_view, traj)`` for the trajectory's ``camera_traj_c2ws``
[25, 4, 4] (OpenCV c2w, frame 0 = the training view) and ``run_video_diffusion(...)`` for the clip [25, 3, h, w] in
[0, 1] at the video model's resolution, upsamples frames 1..24 to training size and rebuilds ``pseudo_stack`` with
centred-K graphdeco ``PseudoCamera`` s (the training view's FoV). Every ``sample_pseudo_interval`` iterations one
pseudo-view adds ``pseudo_cam_weight * L1``; then exactly one ``loss.backward()``. Its rasterizer returns the
accumulated depth ``sum w z`` and ``alpha``.
"""

from __future__ import annotations

import math
import random
from typing import Any

import torch
import torch.nn.functional as F

import v2g

from . import scene as sc
from .graphdeco import GraphdecoCamera

render = sc.render_confidence
V2G = None  # the documented manual patch (docs/integration/viewcrafter.md)


def pseudo_camera(w2c: torch.Tensor, fov_x: float, fov_y: float, width: int, height: int,
                  pseudo_gt: torch.Tensor | None = None) -> GraphdecoCamera:
    m = w2c.numpy()
    cam = GraphdecoCamera(m[:3, :3].T, m[:3, 3], fov_x, fov_y, width, height)
    cam.pseudo_gt = pseudo_gt
    return cam


class ViewCrafterWrapper:
    """The video-model side: trajectories from a training view, an oracle 'diffusion' at a lower resolution."""

    def __init__(self, restorer: Any, video_size: tuple[int, int]) -> None:
        self.restorer, self.video_size = restorer, video_size

    def preprocess_video_diffusion(self, which_train_view: GraphdecoCamera, traj: float
                                   ) -> tuple[torch.Tensor, torch.Tensor]:
        w2c0 = torch.as_tensor(which_train_view.world_view_transform).double().T
        c2w0 = torch.linalg.inv(w2c0)
        c2ws = []
        for k in range(25):  # sideways, turning to the scene; frame 0 is the training view itself
            shift = traj * k / 24
            a = -0.12 * shift
            step = torch.eye(4, dtype=torch.float64)
            step[:3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]],
                                        dtype=torch.float64)
            step[:3, 3] = torch.tensor([shift, 0.05 * shift, 0.0], dtype=torch.float64)
            c2ws.append(c2w0 @ step)
        renders = torch.zeros(25, 3, *self.video_size)  # point-cloud renders (unused by the oracle)
        return renders, torch.stack(c2ws)

    def run_video_diffusion(self, renders: torch.Tensor, c2ws: torch.Tensor, K_video: torch.Tensor) -> torch.Tensor:
        cams = v2g.Cameras.from_c2w(K_video.expand(c2ws.shape[0], 3, 3).clone(), c2ws, *self.video_size)
        return self.restorer(cams)


def training(gaussians: sc.GaussianModel, train_cams: list[GraphdecoCamera], train_images: list[torch.Tensor],
             wrapper: ViewCrafterWrapper, args: Any) -> dict[str, int]:
    rng = random.Random(args.seed)
    pipe, background = object(), torch.zeros(3)
    pseudo_stack: list[GraphdecoCamera] = []
    counts = {"backward": 0, "restorations": 0}
    if V2G is not None:
        V2G.remember(render, gaussians, pipe, background)
    for iteration in range(1, args.iterations + 1):
        if (iteration - 1) % args.guidance_vd_iter == 0 and iteration < args.end_sample_pseudo:
            which = counts["restorations"] % len(train_cams)
            view = train_cams[which]
            renders, c2ws = wrapper.preprocess_video_diffusion(view, args.traj * (1 if which % 2 == 0 else -1))
            h, w = wrapper.video_size
            sx, sy = w / view.image_width, h / view.image_height
            fx = view.image_width / (2 * math.tan(view.FoVx / 2))
            fy = view.image_height / (2 * math.tan(view.FoVy / 2))
            K_video = torch.tensor([[fx * sx, 0, view.image_width / 2 * sx], [0, fy * sy, view.image_height / 2 * sy],
                                    [0, 0, 1]], dtype=torch.float64)
            frames = wrapper.run_video_diffusion(renders, c2ws, K_video)
            if V2G is not None:  # manual patch: the clip in frame order, before the host resizes it
                K_train = torch.tensor([[fx, 0, view.image_width / 2], [0, fy, view.image_height / 2], [0, 0, 1]],
                                       dtype=torch.float64)
                V2G.pseudo_views_reset()
                V2G.capture_video(frames, c2ws, K_train, (view.image_height, view.image_width))
            frames = F.interpolate(frames, size=(view.image_height, view.image_width), mode="bilinear")
            pseudo_stack = [pseudo_camera(torch.linalg.inv(c2ws[k]), view.FoVx, view.FoVy, view.image_width,
                                          view.image_height, frames[k]) for k in range(1, 25)]
            counts["restorations"] += 1
        index = (iteration - 1) % len(train_cams)
        render_pkg = render(train_cams[index], gaussians, pipe, background)
        loss = (render_pkg["render"] - train_images[index]).abs().mean()
        if iteration % args.sample_pseudo_interval == 0 and pseudo_stack:
            pseudo_cam = pseudo_stack[rng.randrange(len(pseudo_stack))]
            pseudo_pkg = render(pseudo_cam, gaussians, pipe, background)
            loss = loss + args.pseudo_cam_weight * (pseudo_pkg["render"] - pseudo_cam.pseudo_gt).abs().mean()
        if V2G is not None:
            loss = loss + V2G.loss(loss)
        loss.backward()
        counts["backward"] += 1
        gaussians.optimizer.step()
        gaussians.optimizer.zero_grad(set_to_none=True)
    return counts
