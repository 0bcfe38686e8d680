"""What the bench executors cost: one tiny multi-scene bench through every executor, with the same report.

The tiny bench of the tests (3 copies of the tests' 32 x 24 scene with different splits, 2 methods, 2 seeds:
12 jobs of 10 steps) runs through ``local`` in this process, ``local --jobs 2``, submitit's local executor and a
local Ray runtime, each from an empty report folder. It prints, per executor, the wall time of ``run_bench``
(training and evaluation), its overhead against the in-process run, the training time the jobs measured
themselves (sum over jobs), and whether the report equals the in-process one with timings removed.

Run: ``python benchmarks/bench_executors.py [--per-task 3] [--steps 10]``. Engines that are not installed are
skipped with the extra that brings them. Timings on a shared machine are inflated.
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "reference_pipelines"))
from _machine import describe_machine
from helpers import build_three_tiny_scenes, timing_free_reports, tiny_config
from v2g.reference_pipelines.bench.executors import LocalExecutor, RayExecutor, SubmititExecutor
from v2g.reference_pipelines.bench.methods import expand_methods
from v2g.reference_pipelines.bench.report import write_report
from v2g.reference_pipelines.bench.scene_list import BenchScene
from v2g.reference_pipelines.bench.suite import BenchSettings, run_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-task", type=int, default=3, help="jobs per task of the process executors")
    ap.add_argument("--steps", type=int, default=10, help="training steps per job")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(describe_machine())
    root = Path(tempfile.mkdtemp(prefix="bench_executors_"))
    scenes = [BenchScene(d.name, d) for d in build_three_tiny_scenes(root / "scenes")]
    cfg = tiny_config(rounds=1, iterations_initial=6, iterations_per_round=4, clip_frames=4)
    cfg.set_total_iterations(args.steps)
    executors: list[tuple[str, Any, str | None]] = [
        ("local, in process", LocalExecutor(jobs=1), None),
        ("local --jobs 2", LocalExecutor(jobs=2, threads=1), None),
        (
            "submitit local",
            SubmititExecutor(folder=root / "submitit", cluster="local", poll_s=0.2),
            "submitit",
        ),
        ("ray local (2 CPUs)", RayExecutor(num_cpus=2), "ray"),
    ]
    print(
        f"tiny bench: 3 scenes x 2 methods x 2 seeds = 12 jobs of {cfg.total_iterations} steps, 32 x 24 px, "
        f"{args.per_task} jobs per task for the process executors"
    )
    print(f"{'executor':<22} {'wall s':>8} {'overhead s':>11} {'jobs train s':>13}  same report")
    base_wall, base_report = None, None
    for name, ex, module in executors:
        if module and importlib.util.find_spec(module) is None:
            print(f"{name:<22} skipped: pip install 'v2g[{'slurm' if module == 'submitit' else module}]'")
            continue
        out = root / name.split()[0] / name.replace(" ", "_")
        s = BenchSettings(
            data=scenes[0].data, out=out, methods=expand_methods(["pseudo:classical", "v2g:classical"]), views=[3],
            seeds=[0, 1], base_config=cfg, downscale=1.0, eval_every=1000, fscore=False, progress=None,
            scenes=scenes, threads=1,
        )  # fmt: skip
        t0 = time.perf_counter()
        result = run_bench(
            s, ex, per_task=1 if isinstance(ex, LocalExecutor) and ex.jobs == 1 else args.per_task
        )
        wall = time.perf_counter() - t0
        write_report(result, s)
        train = sum(r.seconds for res in result["_per_scene"].values() for r in res["_runs"].values())
        rep = timing_free_reports(out)
        if base_wall is None:
            base_wall, base_report = wall, rep
        print(f"{name:<22} {wall:8.1f} {wall - base_wall:11.1f} {train:13.1f}  {rep == base_report}")
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
