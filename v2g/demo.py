"""A self-contained core demo: recover the depth of one view from the teacher flow of a clip.

A procedurally textured scene (ground, back wall, a sphere) is ray-cast analytically along a short camera path. DIS
flow between the clip's frames is the teacher; the depth map of frame 0, started as a constant, is optimised through
``V2GRegularizer`` alone (plus a light smoothness prior) and its error against the exact depth falls as it trains.

Run with ``python -m v2g.demo`` (or the ``v2g-demo`` script); it takes well under a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence

import torch

from v2g.cameras import Cameras
from v2g.config import V2GConfig
from v2g.hookspecs import hookimpl
from v2g.plugins import get_plugin_manager
from v2g.regularizer import V2GRegularizer
from v2g.teacher import DISTeacher

__all__ = ["demo_clip", "main", "run_demo"]


def _texture(points: torch.Tensor) -> torch.Tensor:
    """Deterministic colour (N, 3) in [0, 1] of world points (N, 3): sums of oriented sinusoids at several scales."""
    gen = torch.Generator().manual_seed(7)
    dirs = torch.nn.functional.normalize(torch.randn(24, 3, generator=gen, dtype=points.dtype), dim=1)
    freqs = 2.0 * torch.pi * torch.logspace(0.0, 1.3, 24, dtype=points.dtype)
    phase = torch.rand(24, generator=gen, dtype=points.dtype) * 2 * torch.pi
    mix = torch.rand(24, 3, generator=gen, dtype=points.dtype)
    waves = torch.sin(points @ dirs.T * freqs + phase)  # (N, 24)
    colour = 0.5 + (waves @ mix) / mix.sum(0) * 1.2
    return colour.clamp(0.0, 1.0)


def _raycast(cameras: Cameras) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact RGB (B, 3, H, W) and z-depth (B, 1, H, W) of the demo scene (OpenCV axes: y down, z forward)."""
    height, width = cameras.height, cameras.width
    v, u = torch.meshgrid(
        torch.arange(height, dtype=torch.float64) + 0.5,
        torch.arange(width, dtype=torch.float64) + 0.5,
        indexing="ij",
    )
    pix = torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(-1, 3)
    rgbs, depths = [], []
    for b in range(len(cameras)):
        K, c2w = cameras.K[b].double(), cameras.c2w[b].double()
        rays_cam = pix @ torch.linalg.inv(K).T  # z = 1 in camera space
        dirs = rays_cam @ c2w[:3, :3].T
        origin = c2w[:3, 3]
        t_best = torch.full((dirs.shape[0],), math.inf, dtype=torch.float64)
        # ground y = 1 and back wall z = 7 (planes), sphere at (0.2, 0.2, 4) radius 0.8
        for axis, value in ((1, 1.0), (2, 7.0)):
            t = (value - origin[axis]) / dirs[:, axis]
            t_best = torch.where((t > 0) & (t < t_best), t, t_best)
        centre = torch.tensor([0.2, 0.2, 4.0], dtype=torch.float64)
        oc = origin - centre
        a = (dirs * dirs).sum(1)
        bq = 2.0 * (dirs @ oc)
        c = oc @ oc - 0.8**2
        disc = bq * bq - 4 * a * c
        t_sph = (-bq - disc.clamp_min(0).sqrt()) / (2 * a)
        t_best = torch.where((disc > 0) & (t_sph > 0) & (t_sph < t_best), t_sph, t_best)
        hit = origin + dirs * t_best.unsqueeze(1)
        rgbs.append(_texture(hit).T.reshape(3, height, width))
        depths.append(t_best.reshape(1, height, width))  # rays have camera z = 1, so t is z-depth
    return torch.stack(rgbs).float(), torch.stack(depths).float()


def demo_clip(
    num_frames: int = 5, height: int = 96, width: int = 128
) -> tuple[torch.Tensor, torch.Tensor, Cameras]:
    """The demo clip: frames (T, 3, H, W), exact depths (T, 1, H, W) and cameras on a sideways arc."""
    f = 0.9 * width
    K = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    c2ws = []
    for k in range(num_frames):
        yaw = 0.02 * (k - (num_frames - 1) / 2)
        c, s = math.cos(yaw), math.sin(yaw)
        c2w = torch.eye(4, dtype=torch.float64)
        c2w[:3, :3] = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
        c2w[:3, 3] = torch.tensor([0.06 * k, -0.01 * k, 0.0], dtype=torch.float64)
        c2ws.append(c2w)
    cams = Cameras.from_c2w(K.expand(num_frames, 3, 3), torch.stack(c2ws), height, width)
    rgb, depth = _raycast(cams)
    return rgb, depth, cams.to(dtype=torch.float32)


class _SourceViewZero:
    """Plugin that keeps the pair's source at frame 0: the demo optimises only that view's depth."""

    @hookimpl
    def v2g_select_pair(
        self, candidates: list[tuple[str, int, int]], generator: torch.Generator, step: int
    ) -> tuple[str, int, int] | None:
        mine = [c for c in candidates if c[1] == 0]
        return mine[int(torch.randint(len(mine), (1,), generator=generator))] if mine else None


def _abs_rel(pred: torch.Tensor, gt: torch.Tensor) -> float:
    return float(((pred - gt).abs() / gt).mean())


def run_demo(
    iterations: int = 300,
    *,
    height: int = 96,
    width: int = 128,
    seed: int = 0,
    log_every: int = 50,
    verbose: bool = True,
) -> dict[str, float]:
    """Fits frame 0's depth to the clip's teacher flow; returns the initial and final AbsRel against the truth."""
    torch.manual_seed(seed)
    start = time.perf_counter()
    frames, depth_gt, cams = demo_clip(height=height, width=width)
    pm = get_plugin_manager(autoload=False)
    pm.register(_SourceViewZero())
    reg = V2GRegularizer(V2GConfig(seed=seed), teacher=DISTeacher(), plugin_manager=pm)
    reg.add_clip(frames, cams, clip_id="demo")
    log_depth = torch.full((1, 1, height, width), math.log(float(depth_gt[0].median())), requires_grad=True)
    optim = torch.optim.Adam([log_depth], lr=0.03)

    def render_depth(cameras: Cameras, requires_grad: bool) -> torch.Tensor | None:
        # Only frame 0 has a depth being fitted; the targets get none, so no occlusion test (the scene has no
        # occlusion between these close views, and true target depth would reject a wrong source depth).
        return log_depth.exp() if requires_grad else None

    initial = _abs_rel(log_depth.detach().exp(), depth_gt[:1])
    if verbose:
        print(
            f"v2g core demo: {height}x{width}, {len(cams)} frames, {reg.num_pairs} directed pairs, DIS teacher"
        )
        print(f"  step    0  AbsRel {initial:.4f}")
    for it in range(1, iterations + 1):
        optim.zero_grad()
        out = reg.step(render_depth=render_depth)
        smooth = (log_depth.diff(dim=-1).abs().mean() + log_depth.diff(dim=-2).abs().mean()) * 0.02
        (out.loss + out.info["weight"] * smooth).backward()
        optim.step()
        if verbose and (it % log_every == 0 or it == iterations):
            err = _abs_rel(log_depth.detach().exp(), depth_gt[:1])
            print(
                f"  step {it:4d}  AbsRel {err:.4f}  raw V2G loss {out.info['raw_loss']:.3f}  "
                f"valid {out.info['valid_fraction']:.2f}"
            )
    final = _abs_rel(log_depth.detach().exp(), depth_gt[:1])
    seconds = time.perf_counter() - start
    if verbose:
        print(f"depth AbsRel {initial:.4f} -> {final:.4f} in {seconds:.1f} s")
    return {"abs_rel_initial": initial, "abs_rel_final": final, "seconds": seconds}


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point of ``v2g-demo``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    run_demo(args.iterations, seed=args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
