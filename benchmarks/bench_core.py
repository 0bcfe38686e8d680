"""Speed and memory of the V2G core at the paper's resolution (480 x 720, batch 1).

Prints:
  * the regularizer's own work per step (pair draw, teacher decode, geometry-induced flow, masks, loss, forward and
    backward; depth renders and the teacher excluded), on the CPU and, when available, on CUDA;
  * the teacher precompute of one 49-frame clip (strides 1 and 2, both directions) with DIS MEDIUM, with and
    without the infinity rule's far mask;
  * the teacher cache per directed frame pair.

Run: ``python benchmarks/bench_core.py [--frames 49] [--repeats 50]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe_machine

import v2g
from v2g.demo import demo_clip


def _clip(num_frames: int, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor, v2g.Cameras]:
    return demo_clip(num_frames=num_frames, height=height, width=width)


def bench_step(
    device: str,
    frames: torch.Tensor,
    depth: torch.Tensor,
    cams: v2g.Cameras,
    repeats: int,
    config: v2g.V2GConfig | None = None,
) -> float:
    """Median milliseconds of one V2G update from given depths, forward + backward (``config``: default
    ``V2GConfig()``)."""
    reg = v2g.V2GRegularizer(config if config is not None else v2g.V2GConfig(), teacher=v2g.DISTeacher())
    reg.add_clip(frames[:3], cams[:3], clip_id="bench")
    depth_dev = depth.to(device)
    base = torch.tensor(1.0, device=device)
    times = []
    for k in range(repeats + 5):
        pair = reg.sample_pair()
        src = depth_dev[pair.src : pair.src + 1].clone().requires_grad_()
        dst = depth_dev[pair.dst : pair.dst + 1]
        pair.cameras_src, pair.cameras_dst = pair.cameras_src.to(device), pair.cameras_dst.to(device)
        if device == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        out = reg.loss_from_depths(pair, src, dst, base_loss=base)
        out.loss.backward()
        if device == "cuda":
            torch.cuda.synchronize()
        if k >= 5:
            times.append(time.perf_counter() - start)
    times.sort()
    return 1000.0 * times[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=49)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    height, width = 480, 720
    print(describe_machine())
    t0 = time.perf_counter()
    frames, depth, cams = _clip(args.frames, height, width)
    print(
        f"synthetic {args.frames}-frame clip at {height}x{width} ray-cast in {time.perf_counter() - t0:.1f} s"
    )

    for device in ["cpu"] + (["cuda"] if torch.cuda.is_available() else []):
        ms = bench_step(device, frames, depth, cams, args.repeats)
        print(f"V2G step (flow + masks + loss, forward + backward) on {device}: {ms:.2f} ms median")
        ms = bench_step(device, frames, depth, cams, args.repeats, v2g.V2GConfig.ungated())
        print(f"  the same without the trust gates (V2GConfig.ungated()): {ms:.2f} ms median")

    reg = v2g.V2GRegularizer(v2g.V2GConfig(), teacher=v2g.DISTeacher("medium"))
    start = time.perf_counter()
    reg.add_clip(frames, cams, clip_id="clip")
    seconds = time.perf_counter() - start
    stats = reg.clip_stats("clip")
    print(
        f"teacher precompute, {args.frames} frames, strides 1+2, both directions ({stats['pairs']} directed pairs, "
        f"DIS MEDIUM): {seconds:.2f} s; mean teacher coverage {stats['teacher_coverage']:.2f}"
    )
    off = v2g.V2GRegularizer(v2g.V2GConfig(infinity_parallax_px=None), teacher=v2g.DISTeacher("medium"))
    start = time.perf_counter()
    off.add_clip(frames, cams, clip_id="clip")
    without = time.perf_counter() - start
    print(
        f"  the same without the infinity rule: {without:.2f} s (the rule's far mask: {seconds - without:+.2f} s; "
        f"far fraction {stats['far_fraction']:.3f})"
    )
    per_pair = reg.cache_nbytes() / max(reg.num_pairs, 1)
    print(
        f"teacher cache: {per_pair / 1e6:.3f} MB per directed pair ({reg.cache_nbytes() / 1e6:.1f} MB per clip)"
    )
    if not math.isfinite(per_pair):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
