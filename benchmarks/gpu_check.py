"""A prepared GPU check of v2g: one script, one table, at most about 8 minutes on one H100.

Rows:
  * renderer: the CPU rasterizer against gsplat on the demo scene (images, depth, alpha and the gradients of all
    Gaussian parameters, for one fixed random weighting of the outputs);
  * V2G update at 480 x 720 (flow, masks, loss, forward + backward from given depths) and the training-step ratio
    with gsplat rendering (a pseudo-view step whose render is reused as V2G's source, + the target render);
  * the same update under ``torch.autocast(dtype=bfloat16)``: loss and gradient against float32;
  * device-to-host syncs per step (``torch.cuda.set_sync_debug_mode``; on the CPU the tensor-subclass count of the
    tests);
  * G2V block overhead at CogVideoX-5B sizes with random bf16 weights (``benchmarks/bench_g2v_blocks.py``);
  * peak GPU memory (CPU: peak resident set).

Usage::

    python benchmarks/gpu_check.py                   # a CUDA machine: the full check
    python benchmarks/gpu_check.py --device cpu      # smoke mode at reduced sizes (CI); figures are meaningless

The teacher of the V2G clip is geometric (the flow of the rendered depth, through the ``v2g_teacher_flow`` hook), so
the loss at the rendered depth is near zero and any precision fault shows.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe_machine  # noqa: E402 - found through the path set just above

import v2g  # noqa: E402

Row = tuple[str, str, str]  # check, result, target


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_ms(fn: Callable[[], Any], device: torch.device, repeats: int, warmup: int = 3) -> float:
    times = []
    for k in range(repeats + warmup):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        if k >= warmup:
            times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.float() - b.float()).norm() / b.float().norm().clamp_min(1e-12))


# -- renderer --------------------------------------------------------------------------------------------------------
def _demo_gaussians(
    max_points: int, device: torch.device, downscale: float
) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor, int, int]:
    from v2g.reference_pipelines.data.colmap import read_colmap
    from v2g.reference_pipelines.demo_scene.generate import ensure_demo_scene

    scene = read_colmap(ensure_demo_scene(), downscale=downscale)
    g = torch.Generator().manual_seed(0)
    keep = torch.randperm(scene.points.shape[0], generator=g)[:max_points]
    means = scene.points[keep].float()
    extent = float((means - means.mean(0)).norm(dim=1).median())
    n = means.shape[0]
    scales = torch.full((n, 3), 0.6 * extent / n ** (1 / 3))
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=1)
    opacities = torch.full((n,), 0.7)
    colors = scene.point_colors[keep].float()
    params = [t.to(device) for t in (means, quats, scales, opacities, colors)]
    return params, scene.K[:2].to(device), scene.w2c[:2].to(device), scene.width, scene.height


def check_renderer(device: torch.device, smoke: bool) -> list[Row]:
    from v2g.reference_pipelines.render import make_renderer

    params, Ks, viewmats, width, height = _demo_gaussians(
        300 if smoke else 200_000, torch.device("cpu"), 4.0 if smoke else 1.0
    )
    cpu = make_renderer("cpu")

    def run(render: Any, dev: torch.device) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        leaves = [p.to(dev).clone().requires_grad_() for p in params]
        out = render(*leaves, viewmats.to(dev), Ks.to(dev), width, height)
        g = torch.Generator().manual_seed(1)
        weights = [torch.rand(t.shape, generator=g).to(dev) for t in (out.rgb, out.depth, out.alpha)]
        loss = sum((t * w).sum() for t, w in zip((out.rgb, out.depth, out.alpha), weights))
        loss.backward()
        return [out.rgb.detach().cpu(), out.depth.detach().cpu(), out.alpha.detach().cpu()], [
            p.grad.detach().cpu() for p in leaves
        ]

    start = time.perf_counter()
    images_cpu, grads_cpu = run(cpu, torch.device("cpu"))
    cpu_s = time.perf_counter() - start
    rows: list[Row] = [
        (
            "renderer: CPU rasterizer, demo scene",
            f"{params[0].shape[0]} Gaussians, {width}x{height}, 2 views: forward + backward {cpu_s:.2f} s",
            "runs",
        )
    ]
    if device.type != "cuda":
        rows.append(("renderer: CPU vs gsplat", "skipped (no CUDA device)", "rgb/depth/alpha/grads close"))
        return rows
    images_gs, grads_gs = run(make_renderer("cuda"), device)
    names = ("rgb", "depth", "alpha")
    image_diff = ", ".join(
        f"{n} {float((a - b).abs().max()):.2e}" for n, a, b in zip(names, images_gs, images_cpu)
    )
    grad_diff = ", ".join(
        f"{n} {_rel(a, b):.2e}"
        for n, a, b in zip(("means", "quats", "scales", "opacities", "colors"), grads_gs, grads_cpu)
    )
    rows.append(("renderer: gsplat vs CPU, max |diff|", image_diff, "<= 1e-3 (float32 summation order)"))
    rows.append(("renderer: gsplat vs CPU, gradient rel. L2 error", grad_diff, "<= 1e-2"))
    return rows


# -- V2G -------------------------------------------------------------------------------------------------------------
class _Scene:
    """Random Gaussians in front of a short x-translating trajectory at the check's resolution."""

    def __init__(self, device: torch.device, n: int, height: int, width: int, frames: int = 5) -> None:
        from v2g.reference_pipelines.render import make_renderer

        g = torch.Generator().manual_seed(0)
        self.device, self.height, self.width = device, height, width
        means = torch.rand(n, 3, generator=g) * torch.tensor([4.0, 3.0, 2.0]) - torch.tensor([2.0, 1.5, -3.0])
        quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=1)
        scales = torch.exp(torch.empty(n, 3).uniform_(math.log(0.01), math.log(0.06), generator=g))
        opacities = 0.3 + 0.6 * torch.rand(n, generator=g)
        colors = torch.rand(n, 3, generator=g)
        self.params = [t.to(device).requires_grad_() for t in (means, quats, scales, opacities, colors)]
        f = 0.9 * width
        K = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
        c2w = torch.eye(4).repeat(frames, 1, 1)
        c2w[:, 0, 3] = 0.04 * torch.arange(frames)
        self.cameras = v2g.Cameras.from_c2w(K.expand(frames, 3, 3).clone(), c2w, height, width).to(device)
        self.render = make_renderer("cuda" if device.type == "cuda" else "cpu")
        with torch.no_grad():
            out = self.render_views(self.cameras)
        self.frames = out.rgb.clamp(0, 1)
        self.depths = out.depth

    def render_views(self, cameras: v2g.Cameras) -> Any:
        return self.render(*self.params, cameras.w2c.float(), cameras.K.float(), self.width, self.height)


def _geometric_teacher(scene: _Scene) -> Any:
    class Teacher:
        @v2g.hookimpl
        def v2g_teacher_flow(
            self,
            clip_id: str,
            index_a: list[int],
            index_b: list[int],
            cameras_a: v2g.Cameras,
            cameras_b: v2g.Cameras,
        ) -> torch.Tensor:
            return v2g.geometry_induced_flow(scene.depths[index_a], cameras_a, cameras_b)[0]

    pm = v2g.get_plugin_manager(autoload=False)
    pm.register(Teacher())
    return pm


def check_v2g(device: torch.device, smoke: bool, repeats: int) -> list[Row]:
    height, width = (48, 72) if smoke else (480, 720)
    scene = _Scene(device, 300 if smoke else 200_000, height, width, frames=4 if smoke else 5)
    reg = v2g.V2GRegularizer(v2g.V2GConfig(warmup_updates=0), plugin_manager=_geometric_teacher(scene))
    reg.add_clip(scene.frames, scene.cameras, clip_id="check")
    rows: list[Row] = []

    # the update alone, from given depths (bench_core's measure)
    pair = reg.sample_pair(source=("check", 1))
    exact = scene.depths[pair.src : pair.src + 1]
    target = scene.depths[pair.dst : pair.dst + 1]
    wrong = (exact * 0.9).clone()

    def update(dtype: torch.dtype | None = None, depth: torch.Tensor = wrong) -> tuple[float, torch.Tensor]:
        d = depth.clone().requires_grad_()
        if dtype is None:
            out = reg.loss_from_depths(pair, d, target, base_loss=1.0, sync=False)
        else:
            with torch.autocast(device.type, dtype=dtype):
                out = reg.loss_from_depths(pair, d, target, base_loss=1.0, sync=False)
        out.loss.backward()
        return out.info["raw_loss"], d.grad

    ms = _median_ms(lambda: update(), device, repeats)
    rows.append(
        (
            f"V2G update {height}x{width} (from given depths, fwd + bwd)",
            f"{ms:.2f} ms median",
            "<= 3 ms on an H100; <= 10 ms on 2 CPU cores",
        )
    )

    # autocast bf16 against float32
    loss32, grad32 = update()
    loss16, grad16 = update(torch.bfloat16)
    exact32, _ = update(None, exact)
    exact16, _ = update(torch.bfloat16, exact)
    rows.append(
        ("autocast bf16: loss at the rendered depth", f"{exact16:.2e} (fp32 {exact32:.2e})", "~ fp32")
    )
    rows.append(
        (
            "autocast bf16: loss / gradient vs fp32 (0.9 x depth)",
            f"rel. diff {abs(loss16 - loss32) / max(abs(loss32), 1e-12):.1e} / {_rel(grad16, grad32):.1e}",
            "<= 1e-6 / <= 1e-6",
        )
    )

    # step ratio: a pseudo-view step (render, L1, backward) with and without V2G (its render reused as the source)
    def base_step(with_v2g: bool) -> None:
        view = int(torch.randint(len(scene.cameras), (1,)))
        out = scene.render_views(scene.cameras[view])
        loss = (out.rgb - scene.frames[view : view + 1]).abs().mean()
        if with_v2g:
            p = reg.sample_pair(source=("check", view))
            with torch.no_grad():
                dst = scene.render_views(p.cameras_dst).depth
            src = (
                out.depth
                if (p.clip_id, p.src) == ("check", view)
                else scene.render_views(p.cameras_src).depth
            )
            loss = (
                loss
                + reg.loss_from_depths(p, src, dst, alpha_src=None, base_loss=loss.detach(), sync=False).loss
            )
        loss.backward()
        for t in scene.params:
            t.grad = None

    plain, with_v2g = [], []
    rounds, per_round = (1, 2) if smoke else (max(3, repeats // 5), 5)
    for _ in range(rounds):  # interleaved, so load changes hit both alike
        plain.append(_median_ms(lambda: base_step(False), device, per_round, warmup=1))
        with_v2g.append(_median_ms(lambda: base_step(True), device, per_round, warmup=1))
    t0, t1 = statistics.median(plain), statistics.median(with_v2g)
    rows.append(
        (
            "step ratio with V2G (renderer: " + ("gsplat" if device.type == "cuda" else "CPU") + ")",
            f"{t1 / t0:.3f} ({t0:.1f} -> {t1:.1f} ms, +{t1 - t0:.1f} ms)",
            "<= 1.10 (paper hosts: +21.7-26.5 ms)",
        )
    )

    rows.append(
        (
            "device-to-host syncs per step",
            _count_syncs(reg, scene, device),
            "<= 1 (sync=True), 0 (sync=False)",
        )
    )
    return rows


def _count_syncs(reg: v2g.V2GRegularizer, scene: _Scene, device: torch.device) -> str:
    def step(sync: bool) -> None:
        out = reg.step(
            render_depth=lambda cams, grad: scene.render_views(cams).depth,
            base_loss=torch.ones((), device=device),
            sync=sync,
        )
        out.loss.backward()

    if device.type == "cuda":
        counts = []
        for sync in (True, False):
            step(sync)  # first-use copies (the clip's projection matrices) are not per step
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                torch.cuda.set_sync_debug_mode("warn")
                try:
                    step(sync)
                finally:
                    torch.cuda.set_sync_debug_mode("default")
            counts.append(sum("synchroniz" in str(w.message) for w in caught))
        return f"sync=True: {counts[0]}, sync=False: {counts[1]} (set_sync_debug_mode, incl. renders)"
    try:
        sys.path.insert(0, str(ROOT))
        from tests.core.test_step import Tracked
    except ImportError:
        return "n/a (run from the repository)"
    counts = []
    for sync in (True, False):
        Tracked.reads.clear()
        out = reg.step(
            render_depth=lambda cams, grad: scene.render_views(cams).depth.as_subclass(Tracked),
            base_loss=torch.ones(()).as_subclass(Tracked),
            sync=sync,
        )
        out.loss.backward()
        counts.append(len(Tracked.reads))
    return (
        f"sync=True: {counts[0]}, sync=False: {counts[1]} (reads of tensors derived from depth / base loss)"
    )


# -- G2V and memory --------------------------------------------------------------------------------------------------
def check_g2v(device: torch.device, smoke: bool, run_g2v: bool) -> list[Row]:
    if device.type != "cuda" and not run_g2v:
        return [
            (
                "G2V block overhead, CogVideoX-5B sizes",
                "skipped on the CPU (pass --g2v for the tiny smoke run)",
                "reported",
            )
        ]
    cmd = [sys.executable, str(ROOT / "benchmarks" / "bench_g2v_blocks.py"), "--blocks", "2"]
    if device.type != "cuda":
        cmd += ["--allow-cpu", "--small", "--frames", "5", "--blocks", "1", "--repeats", "1"]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    except subprocess.TimeoutExpired:
        return [("G2V block overhead, CogVideoX-5B sizes", "timed out after 300 s", "reported")]
    lines = [ln.strip() for ln in (done.stdout + done.stderr).splitlines() if ln.strip()]
    result = (
        " | ".join(lines[-3:]) if done.returncode == 0 else f"failed (exit {done.returncode}): {lines[-1:]}"
    )
    return [
        (
            "G2V block overhead, CogVideoX-5B sizes" + (" (tiny smoke)" if device.type != "cuda" else ""),
            result,
            "reported",
        )
    ]


def peak_memory(device: torch.device) -> Row:
    if device.type == "cuda":
        return ("peak GPU memory", f"{torch.cuda.max_memory_allocated(device) / 2**30:.2f} GiB", "reported")
    return (
        "peak resident set (CPU)",
        f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GiB",
        "reported",
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--device",
        default="cuda" if torch.cuda.is_available() else "cpu",
        help="cuda (the full check) or cpu (smoke mode at reduced sizes)",
    )
    ap.add_argument(
        "--repeats", type=int, default=None, help="timed repeats (default 50 on CUDA, 5 on the CPU)"
    )
    ap.add_argument(
        "--g2v", action="store_true", help="on the CPU, also run the tiny G2V smoke (slow to import)"
    )
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("gpu_check: no CUDA device here; run with --device cpu for the smoke mode.")
    if args.threads:
        torch.set_num_threads(args.threads)
    smoke = device.type != "cuda"
    repeats = args.repeats or (3 if smoke else 50)
    start = time.perf_counter()
    print(describe_machine())
    print("mode: " + ("CPU smoke (reduced sizes; figures are not the GPU's)" if smoke else "full GPU check"))
    rows: list[Row] = []
    for section in (
        lambda: check_renderer(device, smoke),
        lambda: check_v2g(device, smoke, repeats),
        lambda: check_g2v(device, smoke, args.g2v),
    ):
        rows.extend(section())
    rows.append(peak_memory(device))
    width = max(len(r[0]) for r in rows)
    print(f"| {'check':<{width}} | result | target |")
    print(f"|{'-' * (width + 2)}|---|---|")
    for check, result, target in rows:
        print(f"| {check:<{width}} | {result} | {target} |")
    print(f"total {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
