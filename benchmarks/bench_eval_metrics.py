"""Cost of the evaluation metrics of ``v2g.eval`` at the paper's resolution (480 x 720).

Prints the median wall time of:
  * PSNR + SSIM of one image, LPIPS-AlexNet of one image (random weights: only the cost is meaningful);
  * sparse-depth sampling of 20k points in 10 views, and the pooled metrics of 3 methods;
  * the reprojection error of 5k shared tracks and one heat map;
  * voxel down-sampling, and precision/recall/F on 50k vs 50k points (torch grid search, and open3d's KD-tree
    when installed);
  * TSDF fusion of 9 views at 240 x 360 (open3d, when installed).

Run: ``python benchmarks/bench_eval_metrics.py [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe_machine

import v2g.eval as ve
from v2g.errors import MissingDependencyError


def _median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _cameras(views: int, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    f = 0.8 * w
    K = torch.tensor([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]]).expand(views, 3, 3).clone()
    w2c = torch.eye(4).repeat(views, 1, 1)
    w2c[:, 0, 3] = torch.linspace(-0.3, 0.3, views)
    return K, w2c


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    r = args.repeats
    print(describe_machine())
    print("(timings on a shared machine are inflated by the other load)")
    g = torch.Generator().manual_seed(0)
    H, W = 480, 720

    img, gt = torch.rand(1, 3, H, W, generator=g), torch.rand(1, 3, H, W, generator=g)
    t = _median_ms(lambda: (ve.psnr(img, gt), ve.ssim(img, gt)), r)
    print(f"PSNR + SSIM, one {W}x{H} image: {t:.1f} ms")
    lp = ve.LPIPS("alex")
    with torch.no_grad():
        print(f"LPIPS-AlexNet, one {W}x{H} image: {_median_ms(lambda: lp(img, gt), r):.1f} ms")

    V, N = 10, 20000
    K, w2c = _cameras(V, H, W)
    pts = torch.cat([torch.rand(N, 2, generator=g) * 2 - 1, 1.5 + torch.rand(N, 1, generator=g)], dim=1)
    depth = 2.0 + 0.1 * torch.rand(V, 1, H, W, generator=g)
    alpha = torch.ones(V, 1, H, W)
    samples = ve.sample_sparse_depth(pts, K, w2c, depth, alpha)
    t = _median_ms(lambda: ve.sample_sparse_depth(pts, K, w2c, depth, alpha), r)
    print(f"sparse depth sampling, {N} points x {V} views: {t:.1f} ms")
    methods = {name: [samples] for name in ("a", "b", "c")}
    print(f"pooled metrics, 3 methods: {_median_ms(lambda: ve.pooled_depth_metrics(methods), r):.1f} ms")

    T = 5000
    uv = torch.rand(T, 2, generator=g) * torch.tensor([W, H])
    err = ve.track_reprojection_error(uv, uv, depth[:1], K[0], w2c[0], K[1], w2c[1], alpha_src=alpha[:1])
    t = _median_ms(
        lambda: ve.track_reprojection_error(
            uv, uv, depth[:1], K[0], w2c[0], K[1], w2c[1], alpha_src=alpha[:1]
        ),
        r,
    )
    print(f"reprojection error, {T} tracks: {t:.1f} ms")
    t = _median_ms(lambda: ve.reprojection_heatmap(uv, err.error, err.valid, vmax=5.0, image=img[0]), r)
    print(f"heat map, {T} tracks on {W}x{H}: {t:.1f} ms")

    P = 50000
    a, b = (
        torch.rand(P, 3, generator=g, dtype=torch.float64),
        torch.rand(P, 3, generator=g, dtype=torch.float64),
    )
    t = _median_ms(lambda: ve.precision_recall_fscore(a, b, 0.01, voxel_size=0, backend="torch"), r)
    print(f"P/R/F {P} vs {P} points, torch grid search: {t:.0f} ms")
    t = _median_ms(lambda: ve.voxel_downsample(a, 0.005), r)
    print(f"voxel down-sampling of {P} points: {t:.0f} ms")
    try:
        t = _median_ms(lambda: ve.precision_recall_fscore(a, b, 0.01, voxel_size=0, backend="open3d"), r)
        print(f"P/R/F {P} vs {P} points, open3d KD-tree: {t:.0f} ms")
        Kt, w2ct = _cameras(9, 240, 360)
        dt = 2.0 + 0.05 * torch.rand(9, 1, 240, 360, generator=g)
        box = ((-1.2, -0.8, 1.8), (1.2, 0.8, 2.2))
        t = _median_ms(lambda: ve.fuse_tsdf(dt, Kt, w2ct, voxel_length=0.01, bounds=box), 1)
        print(f"TSDF fusion, 9 views 360x240, 0.01 voxel over a 2.4-unit box (248^3): {t:.0f} ms")
    except MissingDependencyError as exc:
        print(f"open3d parts skipped: {exc}")


if __name__ == "__main__":
    main()
