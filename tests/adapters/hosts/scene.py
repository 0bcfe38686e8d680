"""Tiny synthetic scenes, host-convention render doubles on our CPU renderer, and an oracle flow teacher.

The render doubles reproduce each host rasterizer's *output convention* (hosts.md section 9) from the CPU renderer's
expected z-depth ``sum w z / alpha`` and ``alpha``:
- 2DGS (GenFusion): ``surf_depth`` (alpha-normalised z) and ``rend_alpha``; image not clamped;
- graphdeco dr_aa (GSFixer): ``depth`` = ``sum w / z`` (an extra pass with colours 1/z), no alpha; image clamped to
  [0, 1]; ``override_color`` replaces the colours;
- guidedvd confidence rasterizer: ``depth`` = ``sum w z`` (accumulated) and ``alpha``.
Cameras are read the way the rasterizer reads them (world_view_transform and a probe of full_proj_transform), never
through v2g.adapters.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import torch
from v2g.reference_pipelines.render import make_renderer

import v2g

from .graphdeco import rasterizer_K_and_w2c

RENDERER = make_renderer("cpu")


@dataclass
class Splats:
    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    colors: torch.Tensor

    def clone(self) -> Splats:
        return Splats(
            *(t.detach().clone() for t in (self.means, self.quats, self.scales, self.opacities, self.colors))
        )


class Adam:
    """Plain Adam (betas 0.9, 0.999, eps 1e-15 as graphdeco), written out so the tests need no torch.optim (whose first
    use imports torch._dynamo, seconds of start-up)."""

    def __init__(self, groups: list[tuple[torch.Tensor, float]]) -> None:
        self.groups = groups
        self.state = [(torch.zeros_like(p), torch.zeros_like(p)) for p, _ in groups]
        self.t = 0

    @torch.no_grad()
    def step(self) -> None:
        self.t += 1
        for (p, lr), (m, v) in zip(self.groups, self.state):
            if p.grad is None:
                continue
            m.mul_(0.9).add_(p.grad, alpha=0.1)
            v.mul_(0.999).addcmul_(p.grad, p.grad, value=0.001)
            p.sub_(lr * (m / (1 - 0.9**self.t)) / ((v / (1 - 0.999**self.t)).sqrt() + 1e-15))

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p, _ in self.groups:
            p.grad = None


class GaussianModel:
    """graphdeco-style Gaussian container: learnable means, colours and opacity logits; Adam as the host's."""

    def __init__(self, splats: Splats, lr_means: float = 2e-3, lr_colors: float = 1e-2) -> None:
        self._xyz = torch.nn.Parameter(splats.means.clone())
        self._color = torch.nn.Parameter(splats.colors.clone())
        self._opacity = torch.nn.Parameter(torch.logit(splats.opacities.clone().clamp(1e-4, 1 - 1e-4)))
        self._rotation = splats.quats.clone()
        self._scaling = splats.scales.clone()
        self.optimizer_type = "default"
        self.optimizer = Adam([(self._xyz, lr_means), (self._color, lr_colors), (self._opacity, 1e-2)])

    @property
    def get_xyz(self) -> torch.Tensor:
        return self._xyz

    @property
    def get_opacity(self) -> torch.Tensor:
        return torch.sigmoid(self._opacity)

    def parameters(self) -> list[torch.Tensor]:
        return [self._xyz, self._color, self._opacity]


def _render_core(camera: object, pc: GaussianModel, colors: torch.Tensor, bg: torch.Tensor | None):
    K, w2c = rasterizer_K_and_w2c(camera)
    return RENDERER(
        pc.get_xyz,
        pc._rotation,
        pc._scaling,
        pc.get_opacity,
        colors,
        w2c[None].float(),
        K[None].float(),
        int(camera.image_width),
        int(camera.image_height),
        near_plane=0.2,
        backgrounds=None if bg is None else bg[None],
    )


def _centre_z(camera: object, means: torch.Tensor) -> torch.Tensor:
    wvt = torch.as_tensor(camera.world_view_transform).float()
    return means @ wvt[:3, 2] + wvt[3, 2]


def render_2dgs(viewpoint_camera, pc, pipe, bg_color, scaling_modifier=1.0, override_color=None):
    out = _render_core(
        viewpoint_camera, pc, pc._color if override_color is None else override_color, bg_color
    )
    return {
        "render": out.rgb[0],
        "surf_depth": out.depth[0],
        "rend_alpha": out.alpha[0],
        "viewspace_points": out.means2d,
        "visibility_filter": out.radii[0] > 0,
        "radii": out.radii[0],
    }


def render_dr_aa(
    viewpoint_camera,
    pc,
    pipe,
    bg_color,
    scaling_modifier=1.0,
    separate_sh=False,
    override_color=None,
    use_trained_exp=False,
):
    colors = pc._color if override_color is None else override_color
    out = _render_core(viewpoint_camera, pc, colors, bg_color)
    z = _centre_z(viewpoint_camera, pc.get_xyz).clamp_min(0.2)
    inv = _render_core(viewpoint_camera, pc, (1.0 / z)[:, None].expand(-1, 3), None).rgb[0, :1]
    radii = out.radii[0]
    return {
        "render": out.rgb[0].clamp(0, 1),
        "viewspace_points": out.means2d,
        "visibility_filter": (radii > 0).nonzero(),
        "radii": radii,
        "depth": inv,
    }


def render_confidence(viewpoint_camera, pc, pipe, bg_color, scaling_modifier=1.0, override_color=None):
    out = _render_core(
        viewpoint_camera, pc, pc._color if override_color is None else override_color, bg_color
    )
    return {
        "render": out.rgb[0],
        "viewspace_points": out.means2d,
        "visibility_filter": out.radii[0] > 0,
        "radii": out.radii[0],
        "depth": out.depth[0] * out.alpha[0],
        "alpha": out.alpha[0],
    }


def render_truth(splats: Splats, cams: v2g.Cameras) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(rgb (T,3,H,W), depth (T,1,H,W), alpha (T,1,H,W)) of the ground-truth splats in v2g cameras."""
    with torch.no_grad():
        out = RENDERER(
            splats.means,
            splats.quats,
            splats.scales,
            splats.opacities,
            splats.colors,
            cams.w2c.float(),
            cams.K.float(),
            cams.width,
            cams.height,
            near_plane=0.2,
        )
    return out.rgb.clamp(0, 1), out.depth, out.alpha


# -------------------------------------------------------------------------------------------------------------------
# scenes
# -------------------------------------------------------------------------------------------------------------------
def two_planes(n_side: int = 12) -> Splats:
    """Flat fronto-parallel Gaussians: x < 0 at z = 2, x >= 0 at z = 3 (camera at the origin looking down +z)."""
    xs = torch.linspace(-1.0, 1.0, n_side)
    gx, gy = torch.meshgrid(xs, xs * 0.75, indexing="xy")
    pts = torch.stack([gx.flatten(), gy.flatten()], 1)
    z = torch.where(pts[:, :1] < 0, 2.0, 3.0)
    means = torch.cat([pts * z / 2.0, z], 1)
    n = means.shape[0]
    g = torch.Generator().manual_seed(0)
    scale = 0.05 * z
    return Splats(
        means,
        torch.tensor([[1.0, 0, 0, 0]]).expand(n, 4).clone(),
        torch.cat([scale, scale, torch.full_like(scale, 1e-3)], 1),
        torch.full((n,), 0.95),
        torch.rand(n, 3, generator=g),
    )


def textured_room(seed: int = 0) -> Splats:
    """A back wall (z = 4) and a box face (z = 2.6) of small textured Gaussians, ~250 splats."""
    g = torch.Generator().manual_seed(seed)
    wall = torch.stack(
        torch.meshgrid(torch.linspace(-2.6, 2.6, 15), torch.linspace(-1.9, 1.9, 11), indexing="xy"), -1
    ).reshape(-1, 2)
    wall = torch.cat([wall, torch.full((wall.shape[0], 1), 4.0)], 1)
    box = torch.stack(
        torch.meshgrid(torch.linspace(-1.0, 0.2, 8), torch.linspace(-0.6, 0.6, 8), indexing="xy"), -1
    ).reshape(-1, 2)
    box = torch.cat([box, torch.full((box.shape[0], 1), 2.6)], 1)
    means = torch.cat([wall, box])
    n = means.shape[0]
    scales = torch.cat([torch.full((wall.shape[0], 3), 0.2), torch.full((box.shape[0], 3), 0.1)])
    scales[:, 2] = 0.02
    return Splats(
        means,
        torch.tensor([[1.0, 0, 0, 0]]).expand(n, 4).clone(),
        scales,
        torch.full((n,), 0.9),
        torch.rand(n, 3, generator=g),
    )


def perturb_depth(splats: Splats, centre: torch.Tensor, amount: float, seed: int) -> Splats:
    """Moves each Gaussian along its ray from ``centre`` by a random factor in [1 - amount, 1 + amount] (sizes too):
    the view from ``centre`` barely changes, the geometry does (the sparse-view ambiguity)."""
    g = torch.Generator().manual_seed(seed)
    factor = 1.0 + amount * (2 * torch.rand(splats.means.shape[0], 1, generator=g) - 1)
    out = splats.clone()
    out.means = centre + (splats.means - centre) * factor
    out.scales = splats.scales * factor
    return out


def look_cameras(
    xs: list[float],
    height: int,
    width: int,
    *,
    z: float = 0.0,
    yaw_per_x: float = -0.12,
    focal: float = 0.9,
    cx_shift: float = 0.0,
) -> v2g.Cameras:
    """Cameras at (x, 0.05 x, z) turning slightly towards the scene centre; off-centre principal point optional."""
    f = focal * width
    K = torch.tensor(
        [[f, 0.0, width / 2 + cx_shift], [0.0, f, height / 2 - cx_shift / 3], [0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )
    c2ws = []
    for x in xs:
        a = yaw_per_x * x
        c2w = torch.eye(4, dtype=torch.float64)
        c2w[:3, :3] = torch.tensor(
            [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64
        )
        c2w[:3, 3] = torch.tensor([x, 0.05 * x, z], dtype=torch.float64)
        c2ws.append(c2w)
    return v2g.Cameras.from_c2w(K.expand(len(xs), 3, 3).clone(), torch.stack(c2ws), height, width)


def depth_error(model: GaussianModel, truth: Splats, cams: v2g.Cameras) -> float:
    """Mean |D - D_gt| / D_gt over pixels covered in both renders, over the cameras."""
    _, gt_depth, gt_alpha = render_truth(truth, cams)
    with torch.no_grad():
        out = RENDERER(
            model.get_xyz,
            model._rotation,
            model._scaling,
            model.get_opacity,
            model._color,
            cams.w2c.float(),
            cams.K.float(),
            cams.width,
            cams.height,
            near_plane=0.2,
        )
    mask = (gt_alpha > 0.5) & (out.alpha > 0.5)
    return float(((out.depth - gt_depth).abs() / gt_depth.clamp_min(1e-6))[mask].mean())


# -------------------------------------------------------------------------------------------------------------------
# oracle teacher
# -------------------------------------------------------------------------------------------------------------------
def _key(image: torch.Tensor) -> str:
    return hashlib.sha1(image.detach().float().contiguous().cpu().numpy().tobytes()).hexdigest()


class OracleTeacher:
    """Flow teacher that knows the truth: each registered frame maps to its true camera and true depth, and the flow
    between two registered frames is the geometry-induced flow of the true depth (invalid pixels: 1e4 px, which the
    core's 96 px rule rejects). Frames are recognised by their exact content."""

    def __init__(self) -> None:
        self.table: dict[str, tuple[v2g.Cameras, torch.Tensor]] = {}
        self.calls = 0

    def register(self, frames: torch.Tensor, cams: v2g.Cameras, depth: torch.Tensor) -> None:
        for i in range(frames.shape[0]):
            self.table[_key(frames[i])] = (cams[i], depth[i : i + 1])

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        flows = []
        for a, b in zip(images_a, images_b):
            cam_a, depth_a = self.table[_key(a)]
            cam_b, depth_b = self.table[_key(b)]
            flow, valid = v2g.geometry_induced_flow(depth_a.double(), cam_a, cam_b, depth_b.double())
            flows.append(torch.where(valid, flow, torch.full_like(flow, 1e4)).float())
        return torch.cat(flows)


def blur(frames: torch.Tensor, sigma: float = 1.2) -> torch.Tensor:
    """Restoration artefact: a separable Gaussian blur of (T, 3, H, W) frames."""
    radius = max(1, int(3 * sigma))
    x = torch.arange(-radius, radius + 1, dtype=frames.dtype)
    k = torch.exp(-(x**2) / (2 * sigma**2))
    k = k / k.sum()
    pad = torch.nn.functional.pad(frames, (radius, radius, radius, radius), mode="replicate")
    c = frames.shape[1]
    out = torch.nn.functional.conv2d(pad, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    return torch.nn.functional.conv2d(out, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)
