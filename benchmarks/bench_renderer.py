"""Forward + backward time and peak memory of the CPU renderer, per (pixel, Gaussian) pair.

Usage: ``python benchmarks/bench_renderer.py [--sizes 10000 50000] [--width 256 --height 192] [--repeats 3]
[--threads 2] [--tile-size 8] [--backend cpu] [--sky]``

A *pair* is a (pixel, Gaussian) pair whose pixel lies in the Gaussian's screen box (gsplat's per-axis radii, the
opacity-aware 3.33-sigma box), so the figure does not depend on how a backend enumerates its work. The scene is N
random Gaussians in a unit cube seen from 3 units away (focal 1.1 W px), scales log-uniform in [0.005, 0.04] world
units (screen sigma about 0.5 to 4 px), SH degree 3, random opacities. Peak memory is the growth of the process's
resident set over its value before the call, sampled every 2 ms by a thread during one forward + backward (CPU), or
``torch.cuda.max_memory_allocated`` growth (CUDA). Times are the best of ``--repeats`` calls after one warm-up:
wall seconds for the forward and the backward, and the process CPU seconds of both together (``cpu s``, summed over
threads: on a shared machine it is the steadier figure; ``cpu s / threads`` is the wall time an idle machine gives
with perfect scaling).

``--sky`` adds what the opt-in sky at infinity (``loop.sky``, ``gs/sky.py``) costs on top of every render: the
map's lookup along the pixel rays and the compositing ``rgb + (1 - alpha) sky`` at the same size, forward and
backward (into the map and the render), best of ``--repeats`` after one warm-up, for the default 8 x 64 map.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import threading
import time

import torch
from typing_extensions import Self
from v2g.reference_pipelines.gs.sky import SkyMap
from v2g.reference_pipelines.render import make_renderer
from v2g.reference_pipelines.render.projection import project_gaussians, quat_scale_to_covar


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def make_bench_scene(n: int, width: int, height: int, seed: int = 0, device: str = "cpu"):
    """The benchmark scene (see the module docstring)."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * 2.0 - 1.0
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.empty(n, 3).uniform_(math.log(0.005), math.log(0.04), generator=g))
    opac = 0.05 + 0.9 * torch.rand(n, generator=g)
    sh = 0.3 * torch.randn(n, 16, 3, generator=g)
    viewmats = torch.eye(4)[None].clone()
    viewmats[0, 2, 3] = 3.0
    f = 1.1 * width
    Ks = torch.tensor([[[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]]])
    return [t.to(device) for t in (means, quats, scales, opac, sh, viewmats, Ks)]


def count_box_pairs(means, quats, scales, opac, viewmats, Ks, width: int, height: int) -> int:
    """(pixel, Gaussian) pairs inside the screen boxes, clipped to the image."""
    proj = project_gaussians(means, quat_scale_to_covar(quats, scales), opac, viewmats, Ks, width, height)
    m = proj.means2d.detach()
    r = proj.radii.long()
    vis = (r > 0).all(-1)
    x0 = torch.clamp(torch.ceil(m[..., 0] - r[..., 0] - 0.5), 0, width)
    x1 = torch.clamp(torch.floor(m[..., 0] + r[..., 0] - 0.5) + 1, 0, width)
    y0 = torch.clamp(torch.ceil(m[..., 1] - r[..., 1] - 0.5), 0, height)
    y1 = torch.clamp(torch.floor(m[..., 1] + r[..., 1] - 0.5) + 1, 0, height)
    return int((((x1 - x0).clamp_min(0) * (y1 - y0).clamp_min(0)) * vis).sum())


def _rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class _PeakRss:
    """Samples the resident set size in a thread; ``peak`` is the maximum growth over the start value, bytes."""

    def __enter__(self) -> Self:
        self.start = _rss_bytes()
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, _rss_bytes() - self.start)
            time.sleep(0.002)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss_bytes() - self.start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 50_000])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tile-size", type=int, default=None)
    ap.add_argument("--backend", default="cpu")
    ap.add_argument(
        "--sky", action="store_true", help="also time the sky at infinity's lookup and compositing"
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    render = make_renderer(args.backend)
    if args.tile_size is not None and hasattr(render, "tile_size"):
        render.tile_size = args.tile_size
    device = "cuda" if args.backend == "cuda" else "cpu"
    print(f"machine: {_cpu_model()}, {os.cpu_count()} logical cores, torch {torch.__version__}, "
          f"threads {torch.get_num_threads()}, backend {args.backend}"
          f"{', tile ' + str(render.tile_size) if hasattr(render, 'tile_size') else ''}")  # fmt: skip
    print(f"{'N':>7} {'pairs':>10} {'fwd s':>7} {'bwd s':>7} {'us/pair':>8} {'cpu s':>7} {'cpu us/pr':>9} "
          f"{'peak MB':>8} {'B/pair':>7}")  # fmt: skip
    for n in args.sizes:
        means, quats, scales, opac, sh, viewmats, Ks = make_bench_scene(
            n, args.width, args.height, device=device
        )
        pairs = count_box_pairs(means, quats, scales, opac, viewmats, Ks, args.width, args.height)
        params = [means, quats, scales, opac, sh]
        for p in params:
            p.requires_grad_(True)
        fwd, bwd, cpu = [], [], []
        peak = 0
        for i in range(args.repeats + 1):
            if device == "cuda":
                torch.cuda.reset_peak_memory_stats()
                base = torch.cuda.memory_allocated()
            with _PeakRss() as mem:
                c0 = time.process_time()
                t0 = time.perf_counter()
                out = render(
                    means, quats, scales, opac, sh, viewmats, Ks, args.width, args.height, sh_degree=3
                )
                loss = out.rgb.mean() + out.depth.mean() + out.alpha.mean()
                if device == "cuda":
                    torch.cuda.synchronize()
                t1 = time.perf_counter()
                loss.backward()
                if device == "cuda":
                    torch.cuda.synchronize()
                t2 = time.perf_counter()
                c2 = time.process_time()
            del out, loss
            cpu.append(c2 - c0)
            fwd.append(t1 - t0)
            bwd.append(t2 - t1)
            peak = max(peak, torch.cuda.max_memory_allocated() - base if device == "cuda" else mem.peak)
            for p in params:
                p.grad = None
        f, b = min(fwd[1:]), min(bwd[1:])  # the first call warms up allocators and caches
        cp = min(cpu[1:])
        print(f"{n:>7} {pairs:>10} {f:>7.3f} {b:>7.3f} {1e6 * (f + b) / pairs:>8.3f} {cp:>7.3f} "
              f"{1e6 * cp / pairs:>9.3f} {peak / 2**20:>8.0f} {peak / pairs:>7.0f}")  # fmt: skip
    if args.sky:
        _time_sky(args.width, args.height, args.repeats, device)


def _time_sky(width: int, height: int, repeats: int, device: str) -> None:
    """Print the sky's forward and backward wall time at ``width`` x ``height`` (module docstring)."""
    _, _, _, _, _, viewmats, Ks = make_bench_scene(1, width, height, device=device)
    sky = SkyMap(torch.tensor([0.0, -1.0, 0.0]), 8, 64).to(device)
    rgb = torch.rand(1, 3, height, width, device=device, requires_grad=True)
    alpha = torch.rand(1, 1, height, width, device=device, requires_grad=True)
    fwd, bwd = [], []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        out = rgb + (1.0 - alpha) * sky(Ks, viewmats, width, height)
        if device == "cuda":
            torch.cuda.synchronize()
        t1 = time.perf_counter()
        out.mean().backward()
        if device == "cuda":
            torch.cuda.synchronize()
        fwd.append(t1 - t0)
        bwd.append(time.perf_counter() - t1)
        sky.texture.grad = rgb.grad = alpha.grad = None
    print(f"sky at infinity (8 x 64 map) at {width} x {height}: fwd {1e3 * min(fwd[1:]):.2f} ms, "
          f"bwd {1e3 * min(bwd[1:]):.2f} ms")  # fmt: skip


if __name__ == "__main__":
    main()
