"""Memory of the teacher cache over one GSFixer-sized round: 7 clips of 49 frames at 480 x 720.

For each clip added it prints the cache in RAM and memory-mapped (``reg.cache_memory()``), the process's anonymous
and file-backed resident memory (``/proc/self/status``), then the peak resident set, the size of the default
(small) checkpoint and of one with the cache, and the V2G update time for a pair held in RAM and for a spilled one.

The frames are random textures and the teacher a cheap synthetic flow (``--teacher dis`` runs OpenCV DIS, about
10 s per clip): the cache's size does not depend on the flow values. Run::

    python benchmarks/bench_memory.py [--clips 7] [--frames 49] [--height 480] [--width 720]
                                      [--budget-mb 1024 | --budget-mb none] [--spill-dir DIR] [--teacher dis]
"""

from __future__ import annotations

import argparse
import io
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe_machine

import v2g


def _status_mb() -> tuple[float, float]:
    """(RssAnon, RssFile) of this process in MB."""
    fields = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            key, _, value = line.partition(":")
            fields[key] = value
    return (
        int(fields.get("RssAnon", "0 kB").split()[0]) / 1024,
        int(fields.get("RssFile", "0 kB").split()[0]) / 1024,
    )


class _SyntheticTeacher:
    """A smooth random flow per pair (a few pixels), cheap at 480 x 720."""

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor:
        b, _, h, w = images_a.shape
        coarse = torch.randn(b, 2, 4, 6, generator=torch.Generator().manual_seed(b * 7919 + h))
        return 3.0 * torch.nn.functional.interpolate(
            coarse, size=(h, w), mode="bilinear", align_corners=False
        )


def _cameras(frames: int, height: int, width: int) -> v2g.Cameras:
    f = 0.9 * width
    K = (
        torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
        .expand(frames, 3, 3)
        .clone()
    )
    c2w = torch.eye(4).repeat(frames, 1, 1)
    c2w[:, 0, 3] = 0.02 * torch.arange(frames)
    return v2g.Cameras.from_c2w(K, c2w, height, width)


def _update_ms(reg: v2g.V2GRegularizer, clip_id: str, height: int, width: int, repeats: int = 10) -> float:
    times = []
    for k in range(repeats + 2):
        pair = reg.sample_pair(source=(clip_id, 1))
        depth = torch.full((1, 1, height, width), 3.0, requires_grad=True)
        start = time.perf_counter()
        out = reg.loss_from_depths(pair, depth, base_loss=1.0)
        out.loss.backward()
        if k >= 2:
            times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=7)
    ap.add_argument("--frames", type=int, default=49)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=720)
    ap.add_argument("--budget-mb", default="1024", help="RAM budget of the teacher cache in MiB, or 'none'")
    ap.add_argument(
        "--spill-dir", default=None, help="folder for the memory-mapped files (default: a temp folder)"
    )
    ap.add_argument("--teacher", choices=("synthetic", "dis"), default="synthetic")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    budget = None if args.budget_mb == "none" else int(float(args.budget_mb) * 2**20)
    print(describe_machine())
    with tempfile.TemporaryDirectory(prefix="v2g-bench-memory-") as tmp:
        spill = Path(args.spill_dir) if args.spill_dir else Path(tmp)
        teacher = v2g.DISTeacher() if args.teacher == "dis" else _SyntheticTeacher()
        reg = v2g.V2GRegularizer(v2g.V2GConfig(), teacher=teacher, cache_budget_bytes=budget, spill_dir=spill)
        cams = _cameras(args.frames, args.height, args.width)
        anon0, file0 = _status_mb()
        print(
            f"round: {args.clips} clips x {args.frames} frames at {args.height}x{args.width}; budget "
            f"{'none' if budget is None else f'{budget / 2**20:.0f} MiB'}; teacher {args.teacher}; start RssAnon "
            f"{anon0:.0f} MB, RssFile {file0:.0f} MB"
        )
        print(
            f"{'clip':>4} {'add s':>6} {'cache RAM MB':>12} {'spilled MB':>10} {'RssAnon MB':>10} {'RssFile MB':>10}"
        )
        for k in range(args.clips):
            frames = 0.1 + 0.8 * torch.rand(
                args.frames, 3, args.height, args.width, generator=torch.Generator().manual_seed(k)
            )
            start = time.perf_counter()
            reg.add_clip(frames, cams, clip_id=f"round0/clip{k}")
            seconds = time.perf_counter() - start
            del frames
            memory = reg.cache_memory()
            anon, file = _status_mb()
            print(
                f"{k:>4} {seconds:>6.1f} {memory['ram_bytes'] / 1e6:>12.0f} {memory['spilled_bytes'] / 1e6:>10.0f} "
                f"{anon:>10.0f} {file:>10.0f}"
            )
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        buffer = io.BytesIO()
        torch.save(reg.state_dict(), buffer)
        print(
            f"peak resident set {peak:.0f} MB; teacher cache {reg.cache_nbytes() / 1e6:.0f} MB in all "
            f"({reg.cache_nbytes() / 1e6 / args.clips:.0f} MB per clip)"
        )
        print(
            f"checkpoint (default, without the cache): {buffer.tell() / 1e3:.1f} kB; with include_cache=True it "
            f"would hold the {reg.cache_nbytes() / 1e6:.0f} MB cache"
        )
        spilled = [c for c in reg.clip_ids if reg.clip_stats(c)["spilled"]]
        in_ram = [c for c in reg.clip_ids if not reg.clip_stats(c)["spilled"]]
        for label, ids in (("in RAM", in_ram), ("memory-mapped", spilled)):
            if ids:
                ms = _update_ms(reg, ids[-1], args.height, args.width)
                print(f"V2G update (from given depths, fwd + bwd) for a pair {label}: {ms:.1f} ms median")


if __name__ == "__main__":
    main()
