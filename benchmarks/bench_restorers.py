"""What each ``--degrade`` family does to V2G's teacher, and what the restorers cost, on the demo scene.

For one GSFixer-style clip between two training views of the demo scene (oracle frames at the clip's cameras), it
prints, per artefact family at level 1 and 0.5:
  * the DIS (MEDIUM) teacher's end-point error against the ground-truth flow between consecutive frames (the flow
    induced by the oracle's exact depth and the known cameras, non-occluded pixels), mean and fraction > 1 px;
  * the photometric change (mean |degraded - clean|).
A family keeps "motion true" when its teacher error stays close to the clean oracle's.

It also times the oracle, the classical restorer and each family on that clip.

Run: ``python benchmarks/bench_restorers.py [--frames 13] [--downscale 2]``. Timings on a shared machine are inflated.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe_machine
from v2g.reference_pipelines.data.colmap import read_colmap
from v2g.reference_pipelines.data.splits import load_split
from v2g.reference_pipelines.demo_scene.generate import ensure_demo_scene
from v2g.reference_pipelines.demo_scene.oracle import demo_oracle
from v2g.reference_pipelines.loop.trajectories import gsfixer_clips
from v2g.reference_pipelines.restorers.classical import ClassicalRestorer
from v2g.reference_pipelines.restorers.degrade import FAMILIES, degrade
from v2g.reference_pipelines.restorers.oracle import call_oracle
from v2g.reference_pipelines.restorers.protocol import ClipToRestore

import v2g


def _gt_flow(depth: torch.Tensor, cams: v2g.Cameras) -> tuple[torch.Tensor, torch.Tensor]:
    n = len(cams)
    return v2g.geometry_induced_flow(depth[:-1], cams[list(range(n - 1))], cams[list(range(1, n))], depth[1:])


def _teacher_error(
    frames: torch.Tensor, depth: torch.Tensor, cams: v2g.Cameras, teacher
) -> tuple[float, float]:
    flow = teacher(frames[:-1], frames[1:])
    gt, valid = _gt_flow(depth, cams)
    epe = (flow - gt).norm(dim=1, keepdim=True)[valid]
    return float(epe.mean()), float((epe > 1.0).float().mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=13)
    ap.add_argument("--downscale", type=float, default=2.0)
    args = ap.parse_args()
    print(describe_machine())
    scene = read_colmap(ensure_demo_scene(), downscale=args.downscale)
    split = load_split(scene, 3)
    traj = gsfixer_clips(scene.K[split.train], scene.w2c[split.train], args.frames)[0]
    H, W = scene.height, scene.width
    cams = traj.cameras(H, W)
    t0 = time.perf_counter()
    rgb, depth = call_oracle(demo_oracle, traj.K, traj.w2c, H, W)
    t_oracle = time.perf_counter() - t0
    teacher = v2g.DISTeacher()
    print(f"clip: {args.frames} frames at {W}x{H}, GSFixer path between training views {split.train[:2]}")
    print(f"oracle ray casting: {t_oracle:.2f} s ({t_oracle / args.frames * 1000:.0f} ms/frame)")

    refs = {
        0: scene.images[split.train[traj.references[0]]],
        args.frames - 1: scene.images[split.train[traj.references[args.frames - 1]]],
    }
    clip = ClipToRestore(frames=rgb, depths=depth, alphas=(depth > 0).float(), cameras=cams, references=refs)
    t0 = time.perf_counter()
    ClassicalRestorer().restore(clip)
    print(f"classical restorer (exact depth, temporal filter on): {time.perf_counter() - t0:.2f} s")

    gt, valid = _gt_flow(depth, cams)
    mag = gt.norm(dim=1, keepdim=True)[valid]
    print(
        f"ground-truth flow between consecutive frames: mean {float(mag.mean()):.2f} px, "
        f"max {float(mag.max()):.1f} px, non-occluded {float(valid.float().mean()):.1%} of pixels"
    )
    clean = _teacher_error(rgb, depth, cams, teacher)
    print("\n| family | level | teacher EPE (px) | EPE > 1 px | mean abs change | time (s) |")
    print("|---|---|---|---|---|---|")
    print(f"| clean oracle | 0 | {clean[0]:.3f} | {clean[1]:.3f} | 0 | - |")
    for family in FAMILIES:
        for level in (1.0, 0.5):
            t0 = time.perf_counter()
            out = degrade(rgb, level, family, seed=0, clip_id="bench", depths=depth, cameras=cams)
            dt = time.perf_counter() - t0
            err = _teacher_error(out, depth, cams, teacher)
            change = float((out - rgb).abs().mean())
            print(f"| {family} | {level} | {err[0]:.3f} | {err[1]:.3f} | {change:.3f} | {dt:.2f} |")


if __name__ == "__main__":
    main()
