"""guidedvd-style ViewCrafter host double (hosts.md 4.2), from the documented loop structure only.

``training(...)`` is one monolithic function. Each iteration: the main view's L1, plus (every
``sample_pseudo_interval`` iterations after ``start_sample_pseudo``) ``pseudo_cam_weight * L1`` of one pseudo view,
then exactly one ``loss.backward()`` and the step. After iteration ``k * guidance_vd_iter + 1`` it pops an **int**
``which_train_view`` and asks ``ViewCrafterWrapper.preprocess_video_diffusion(which_train_view)`` (an index into the
wrapper's ``train_cams``) for ``camera_traj_c2ws`` [25, 4, 4] (a tensor the host turns into **numpy** at once; OpenCV
c2w, frame 0 = the training view), ``run_video_diffusion(...)`` for the clip [25, 3, h, w] in [0, 1] at the video
model's size, resizes it to the training size and rebuilds ``pseudo_stack`` (frames 1..24) with centred-K graphdeco
``PseudoCamera`` s (the current training view's FoV and size). Its rasterizer returns the accumulated depth
``sum w z`` and ``alpha``.
"""

from __future__ import annotations

import math
import random
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

import v2g

from . import scene as sc
from .graphdeco import GraphdecoCamera

render = sc.render_confidence
V2G = None  # the documented manual patch (docs/integration/viewcrafter.md)


class PseudoCamera(GraphdecoCamera):
    """guidedvd's scene/cameras.py L67-93 signature: (R, T, FoVx, FoVy, width, height, ..., pseudo_gt, mask)."""

    def __init__(
        self,
        R: np.ndarray,
        T: np.ndarray,
        FoVx: float,
        FoVy: float,
        width: int,
        height: int,
        fid: int = 0,
        pseudo_gt: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> None:
        super().__init__(R, T, FoVx, FoVy, width, height)
        self.fid, self.pseudo_gt, self.mask = fid, pseudo_gt, mask


def centred_K(fov_x: float, fov_y: float, height: int, width: int) -> torch.Tensor:
    """graphdeco's getProjectionMatrix pinhole: fov2focal and the image centre."""
    fx, fy = width / (2 * math.tan(fov_x / 2)), height / (2 * math.tan(fov_y / 2))
    return torch.tensor([[fx, 0, width / 2], [0, fy, height / 2], [0, 0, 1]], dtype=torch.float64)


def pseudo_camera(
    w2c: torch.Tensor,
    fov_x: float,
    fov_y: float,
    width: int,
    height: int,
    pseudo_gt: torch.Tensor | None = None,
) -> GraphdecoCamera:
    m = w2c.numpy()
    return PseudoCamera(m[:3, :3].T, m[:3, 3], fov_x, fov_y, width, height, pseudo_gt=pseudo_gt)


class TrainCameraInfo(NamedTuple):
    """The ``CameraInfo`` fields of guidedvd's scene/dataset_readers.py L46-60 the wrapper's ``train_cams`` carry."""

    uid: int
    R: np.ndarray
    T: np.ndarray
    FovY: float
    FovX: float
    width: int
    height: int


class ViewCrafterWrapper:
    """The video-model side: trajectories from a training view (an index into ``train_cams``), an oracle 'diffusion'
    at a lower resolution than the training images."""

    def __init__(self, train_cams: list[TrainCameraInfo], restorer: Any, video_size: tuple[int, int]) -> None:
        self.train_cams, self.restorer, self.video_size = train_cams, restorer, video_size
        self._trajectory: torch.Tensor | None = (
            None  # the real wrapper keeps its DUSt3R state between the calls
        )

    def preprocess_video_diffusion(
        self,
        which_train_view: int = 0,
        defined_camera_traj_c2ws: Any = None,
        pc_render_single_view: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(point-cloud renders [25, h, w, 3], camera_traj_c2ws [25, 4, 4] float32 tensor); frame 0 = the view."""
        cam = self.train_cams[which_train_view]
        w2c0 = torch.eye(4, dtype=torch.float64)
        w2c0[:3, :3] = torch.as_tensor(cam.R).T
        w2c0[:3, 3] = torch.as_tensor(cam.T)
        c2w0 = torch.linalg.inv(w2c0)
        traj = 1.0 if which_train_view % 2 == 0 else -1.0
        c2ws = []
        for k in range(25):  # sideways, turning to the scene
            shift = traj * k / 24
            a = -0.12 * shift
            step = torch.eye(4, dtype=torch.float64)
            step[:3, :3] = torch.tensor(
                [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]],
                dtype=torch.float64,
            )
            step[:3, 3] = torch.tensor([shift, 0.05 * shift, 0.0], dtype=torch.float64)
            c2ws.append(c2w0 @ step)
        self._trajectory = torch.stack(c2ws)
        self._fov = (cam.FovX, cam.FovY)
        return torch.zeros(25, *self.video_size, 3), self._trajectory.float()

    def run_video_diffusion(
        self,
        point_cloud_render_results: torch.Tensor,
        guidance_images: torch.Tensor,
        guidance_masks: Any = None,
        guidance_depths: Any = None,
        no_guidance: bool = False,
    ) -> torch.Tensor:
        """The clip [25, 3, h, w] in [0, 1] at the video model's size."""
        h, w = self.video_size
        K_video = centred_K(*self._fov, h, w)
        cams = v2g.Cameras.from_c2w(K_video.expand(25, 3, 3).clone(), self._trajectory, h, w)
        frames = self.restorer(cams)
        train_h, train_w = guidance_images.shape[-2:]  # the oracle also knows the clip at the training size
        if hasattr(self.restorer, "register_resized"):
            self.restorer.register_resized(frames, cams.resize(train_h, train_w))
        return frames


def training(
    gaussians: sc.GaussianModel,
    train_cams: list[GraphdecoCamera],
    train_images: list[torch.Tensor],
    vc_wrapper: ViewCrafterWrapper,
    args: Any,
) -> dict[str, int]:
    rng = random.Random(args.seed)
    pipe, background = object(), torch.zeros(3)
    pseudo_stack: list[GraphdecoCamera] | None = None
    counts = {"backward": 0, "restorations": 0}
    vd_generated_indices: list[int] = []
    if V2G is not None:  # manual patch: the render context, once
        V2G.remember(render, gaussians, pipe, background)
    for iteration in range(1, args.iterations + 1):
        index = (iteration - 1) % len(train_cams)
        viewpoint_cam = train_cams[index]
        render_pkg = render(viewpoint_cam, gaussians, pipe, background)
        loss = (render_pkg["render"] - train_images[index]).abs().mean()
        if (
            iteration % args.sample_pseudo_interval == 0
            and args.start_sample_pseudo < iteration < args.end_sample_pseudo
            and pseudo_stack
        ):
            pseudo_cam = pseudo_stack[rng.randrange(len(pseudo_stack))]
            pseudo_pkg = render(pseudo_cam, gaussians, pipe, background)
            loss = loss + args.pseudo_cam_weight * (pseudo_pkg["render"] - pseudo_cam.pseudo_gt).abs().mean()
        if V2G is not None:  # manual patch: just before the one backward()
            loss = loss + V2G.loss(loss, iteration=iteration)
        loss.backward()
        counts["backward"] += 1
        gaussians.optimizer.step()
        gaussians.optimizer.zero_grad(set_to_none=True)
        if (iteration - 1) % args.guidance_vd_iter == 0 and iteration < args.end_sample_pseudo:
            if not vd_generated_indices:
                vd_generated_indices = list(range(len(train_cams)))[::-1]
            which_train_view = vd_generated_indices.pop()
            pc_render_results, camera_traj_c2ws = vc_wrapper.preprocess_video_diffusion(which_train_view)
            camera_traj_c2ws = camera_traj_c2ws.cpu().numpy()  # as the host: numpy from here on
            H, W = viewpoint_cam.image_height, viewpoint_cam.image_width
            diffusion_results = vc_wrapper.run_video_diffusion(
                pc_render_results, guidance_images=torch.zeros(25, 3, H, W)
            )
            if V2G is not None:  # manual patch: the clip in frame order, before the host resizes it
                V2G.capture_guidedvd(diffusion_results, camera_traj_c2ws, viewpoint_cam)
            diffusion_results = F.interpolate(
                diffusion_results.float(), size=(H, W), mode="bilinear", align_corners=False
            )
            pseudo_stack = [
                pseudo_camera(
                    torch.linalg.inv(torch.from_numpy(camera_traj_c2ws[k]).double()),
                    viewpoint_cam.FoVx,
                    viewpoint_cam.FoVy,
                    W,
                    H,
                    diffusion_results[k],
                )
                for k in range(1, 25)
            ]
            counts["restorations"] += 1
    return counts
