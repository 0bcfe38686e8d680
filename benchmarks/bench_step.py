"""Training-step time of the co-refinement loop with and without V2G, measured in one run.

Both runs use the same scene, seed and schedule; each is brought to its first co-refinement round (pseudo-views and,
for +V2G, the restored clips in the regularizer), then steps of the two are timed interleaved (so load changes on a
shared machine hit both alike) and the medians compared; the last mode is the cached target without the trust gates
(``v2g.V2GConfig(arbitration_margin=None, edge_rtol=None, reliability_weight=False)``). Targets: ratio <= 1.25
with the target depth rendered, <= 1.15 with the cached target and the trust gates on (the paper's hosts pay +37 % to
+85 %). Prints the machine it ran on; never asserts.

Usage::

    python benchmarks/bench_step.py [--data DIR] [--downscale 2] [--steps 30] [--warmup-steps 60] [--device cpu]

Without ``--data`` it uses the embedded demo scene (generated on first use).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    dev = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return (
        f"{platform.system()} {platform.machine()} ({cpu}), {os.cpu_count()} logical CPUs, torch "
        f"{torch.__version__} with {torch.get_num_threads()} threads, {dev}, python {platform.python_version()}"
    )


def main(argv: list[str] | None = None) -> int:
    from v2g.reference_pipelines.config import PipelineConfig
    from v2g.reference_pipelines.demo_scene.generate import ensure_demo_scene
    from v2g.reference_pipelines.loop.corefine import CoRefinement
    from v2g.reference_pipelines.restorers.registry import make_restorer
    from v2g.reference_pipelines.session import load_scene, make_renderer_for

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--downscale", type=float, default=2.0)
    ap.add_argument("--warmup-steps", type=int, default=60, help="real-view steps before the first round")
    ap.add_argument("--steps", type=int, default=30, help="timed steps per mode")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    ap.add_argument(
        "--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)"
    )
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    data = Path(args.data) if args.data else ensure_demo_scene()
    scene, split = load_scene(data, args.views, args.downscale)
    device = torch.device(args.device)
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        import v2g

        no_gates = v2g.V2GConfig(arbitration_margin=None, edge_rtol=None, reliability_weight=False)
        modes = (
            ("baseline", False, "render", None),
            ("+V2G", True, "render", None),
            ("+V2G cached", True, "cached", None),
            ("cached, no trust gates", True, "cached", no_gates),
        )
        for name, use_v2g, target, v2g_config in modes:
            cfg = PipelineConfig(seed=0)
            cfg.loop.v2g_target_depth = target
            cfg.loop.iterations_initial = args.warmup_steps
            cfg.loop.rounds, cfg.loop.iterations_per_round = 1, args.steps + 10
            cfg.loop.use_v2g = use_v2g
            cfg.loop.checkpoint_every = 0
            run = CoRefinement(
                scene,
                split.train,
                cfg,
                make_renderer_for(device),
                make_restorer("none"),
                Path(tmp) / name.replace(" ", "_").replace(",", ""),
                device=device,
                progress=False,
                v2g_config=v2g_config,
            )
            run.run(stop_at=args.warmup_steps)
            run.restore_round(0)
            for _ in range(3):  # untimed: first-call allocations
                run.step_once()
            runs[name] = run
        times: dict[str, list[float]] = {name: [] for name in runs}
        reused = {name: 0 for name in runs}
        for _ in range(args.steps):
            for name, run in runs.items():
                if device.type == "cuda":
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
                res = run.step_once()
                if device.type == "cuda":
                    torch.cuda.synchronize()
                times[name].append(time.perf_counter() - t0)
                reused[name] += int(bool(res.extra.get("reused_render")))
    base = statistics.median(times["baseline"])
    print(f"machine: {_machine()}")
    print(
        f"scene: {data} at {scene.width}x{scene.height}, {args.views} views; Gaussians: "
        + ", ".join(f"{n} {len(r.trainer.model)}" for n, r in runs.items())
    )
    print(f"step = 1 real + 1 pseudo view; median of {args.steps} interleaved steps per mode")
    for name in runs:
        med = statistics.median(times[name])
        extra = (
            ""
            if name == "baseline"
            else (
                f"  ratio {med / base:.3f} (target <= {1.25 if name == '+V2G' else 1.15}), pseudo render reused as "
                f"V2G source in {reused[name]}/{args.steps} steps"
            )
        )
        print(f"  {name:<22} {1e3 * med:8.1f} ms{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
