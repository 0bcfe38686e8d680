"""``bi-flowgs bench``: the argument parser and the command (:mod:`..bench` runs it)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError

from ..bench.executors import EXECUTORS
from ..bench.methods import DEFAULT_METHODS, expand_methods
from ..bench.runner import stderr_progress
from ..config import PRESETS
from .config_options import add_config_options
from .eval import add_lpips_options

__all__ = [
    "add_bench_parser",
    "add_scale_options",
    "base_config_from_args",
    "executor_from_args",
    "settings_from_args",
]

#: Fields every bench method sets itself (:func:`..bench.runner.method_config`): no option for them.
_METHOD_FIELDS = ("loop.use_v2g", "loop.log_every", "loop.checkpoint_every")


def add_bench_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``bi-flowgs bench`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "bench",
        help="compare methods x views x seeds under identical settings; writes a report folder",
        description="Methods: 3dgs | pseudo:RESTORER[+FAMILIES] | v2g:RESTORER[+FAMILIES][@lam=L][@raw]"
        "[@paper|@trust|@ungated][@FIELD=VALUE][@dis_preset=P][@dis_min_width=N] (FIELD: a V2GConfig field; "
        "dis_*: the DIS flow teacher's settings). "
        "Results from the oracle restorer are ground truth (an upper bound) and labelled as such.",
    )
    p.add_argument(
        "--data",
        nargs="+",
        default=None,
        metavar="SCENE",
        help="scene folders in the COLMAP layout, or generated scenes: demo, orbit, forward (default: demo); "
        "several scenes give one aggregated report (each scene's own in OUT/scenes/NAME)",
    )
    p.add_argument("--out", default="bi-flowgs-bench", help="report folder (runs under OUT/runs)")
    p.add_argument("--views", type=int, nargs="+", default=[3], help="training-view settings (e.g. 3 6 9)")
    p.add_argument("--methods", nargs="*", default=list(DEFAULT_METHODS), help="method specs (see above)")
    p.add_argument(
        "--seeds", type=int, default=3, help="number of seeds (0 .. N-1); every figure has its spread"
    )
    p.add_argument(
        "--degrade", type=float, default=0.5, metavar="L", help="artefact level of --families (0..1)"
    )
    p.add_argument(
        "--families",
        nargs="*",
        default=[],
        metavar="F",
        help="per family (texture, hallucination, swim, pose_drift, flicker, blur, or a,b sets): add "
        "pseudo:R+F and v2g:R+F with R = --family-restorer",
    )
    p.add_argument("--family-restorer", default="oracle")
    p.add_argument(
        "--lambdas",
        type=float,
        nargs="*",
        default=[],
        metavar="L",
        help="lambda sweep (paper 0.007 0.014 0.028): v2g with and without the resolution normalisation",
    )
    p.add_argument(
        "--lambda-families", default="", metavar="F", help="artefacts of the lambda sweep (default none)"
    )
    p.add_argument("--lambda-restorer", default="oracle")
    p.add_argument("--baseline", default=None, help="Geo. Avg baseline of the main table (default: 3dgs)")
    p.add_argument(
        "--iterations", type=int, default=None, metavar="N", help="steps per run (default: the config's)"
    )
    p.add_argument(
        "--downscale", type=float, default=None, metavar="F", help="default: the preset's (cpu 2, paper 1)"
    )
    p.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="the base pipeline config of every run (see `bi-flowgs train --help`; default: cpu); the "
        "--init.*, --optim.*, --densify.* and --loop.* options below override it (V2G is set per method)",
    )
    p.add_argument("--eval-every", type=int, default=0, metavar="N", help="curve interval (default: a tenth)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (shared machines: 1 or 2)")
    add_lpips_options(p)
    p.add_argument(
        "--tau",
        type=float,
        default=None,
        help="F-score threshold in dataset units (default: two pixels' footprint at the median reference depth)",
    )
    p.add_argument(
        "--gt-points",
        default=None,
        metavar="FILE",
        help="F-score reference points (.npy (M, 3) or .ply, dataset frame; default: the scene's depth_gt)",
    )
    p.add_argument(
        "--fscore-icp",
        choices=("auto", "none", "rigid", "similarity"),
        default="auto",
        help="F-score alignment refinement (auto: none for depth_gt, similarity ICP as T&T for --gt-points)",
    )
    p.add_argument("--no-fscore", action="store_true", help="skip the F-scores (centres and TSDF surface)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="never train: report from the finished runs in OUT/runs (also those of an older version)",
    )
    add_scale_options(p)
    add_config_options(p, v2g=False, exclude=_METHOD_FIELDS)
    p.set_defaults(func=_cmd_bench)
    return p


def base_config_from_args(args: argparse.Namespace) -> tuple[Any, float]:
    """The bench's shared pipeline config and image downscale: ``--preset`` < ``--iterations`` < the given
    ``--SECTION.FIELD`` options (the precedence of ``train``, :mod:`.resolve`).

    Raises:
        ConfigError: a value that does not parse or is out of its range, naming the option.
    """
    from .resolve import layered_pipeline, parsed_fields

    preset = PRESETS[args.preset or "cpu"]
    layers = [(f"--preset {preset.name}", preset.make().to_dict())] if args.preset else []
    cfg, _ = layered_pipeline(layers, iterations=args.iterations, given=parsed_fields(args)[0])
    downscale = preset.downscale if args.downscale is None else float(args.downscale)
    return cfg, downscale


def add_scale_options(p: argparse.ArgumentParser) -> None:
    """The options of multi-scene benches and of where their jobs run (``--scenes``, ``--executor`` ...)."""
    g = p.add_argument_group("scenes and executors (docs/scale.md)")
    g.add_argument(
        "--scenes",
        default=None,
        metavar="FILE",
        help="a scenes file: one folder or generated-scene name per line with optional name=, downscale=, "
        "views=3,6,9, gt_points=, tau= (instead of --data)",
    )
    g.add_argument(
        "--executor", choices=EXECUTORS, default="local", help="where the runs go (default: local)"
    )
    g.add_argument("--jobs", type=int, default=1, metavar="N", help="local: parallel processes (default 1)")
    g.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="N",
        help="resubmissions of a failed or killed job (default 2)",
    )
    g.add_argument(
        "--jobs-per-task",
        type=int,
        default=1,
        metavar="K",
        help="runs per task, one after the other (fewer, longer Slurm jobs; Python and torch start once each)",
    )
    g.add_argument("--partition", default=None, help="slurm: the partition")
    g.add_argument("--gpus-per-job", type=int, default=0, metavar="N", help="slurm/ray: GPUs per job")
    g.add_argument("--cpus-per-job", type=int, default=1, metavar="N", help="slurm/ray: CPUs per job")
    g.add_argument("--mem-gb", type=float, default=None, metavar="GB", help="slurm: memory per job")
    g.add_argument("--time-min", type=int, default=60, metavar="MIN", help="slurm: time limit per job")
    g.add_argument(
        "--array-parallelism", type=int, default=64, metavar="N", help="slurm: at most N array jobs at once"
    )
    g.add_argument(
        "--slurm-cluster",
        choices=("auto", "slurm", "local"),
        default="auto",
        help="slurm: submitit's cluster (local: separate processes on this machine, for testing)",
    )
    g.add_argument(
        "--ray-address", default=None, help="ray: a running cluster (auto, ray://HOST:10001); default local"
    )


def settings_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~..bench.suite.BenchSettings` of parsed ``bench`` arguments.

    Raises:
        ConfigError: no methods, fewer than one seed, a bad level, or a spec that does not parse.
    """
    from ..bench.suite import BenchSettings

    if args.seeds < 1:
        raise ConfigError(
            f"--seeds: expected at least 1, got {args.seeds}.", expected=">= 1", actual=args.seeds
        )
    if not 0.0 <= args.degrade <= 1.0:
        raise ConfigError(f"--degrade: expected a level in [0, 1], got {args.degrade}.", actual=args.degrade)
    methods = expand_methods(
        args.methods,
        families=args.families,
        family_restorer=args.family_restorer,
        lambdas=args.lambdas,
        lambda_families=args.lambda_families,
        lambda_restorer=args.lambda_restorer,
    )
    if not methods:
        raise ConfigError("--methods: expected at least one method (or --families / --lambdas), got none.")
    cfg, downscale = base_config_from_args(args)
    from ..bench.scene_list import read_scenes_file, scenes_from_data
    from ..demo_scene.scenes import resolve_data

    if args.scenes is not None and args.data:
        raise ConfigError("--scenes and --data: give the scenes one way, not both.")
    if args.scenes is not None:
        scenes = read_scenes_file(args.scenes, resolve=resolve_data)
    else:  # folders or generated scenes' names; none: the demo scene
        scenes = scenes_from_data(args.data, resolve=resolve_data) if args.data else []
    data = scenes[0].data if scenes else resolve_data(None)
    return BenchSettings(
        data=data,
        scenes=scenes if len(scenes) > 1 or args.scenes is not None else [],
        threads=args.threads,
        out=Path(args.out),
        methods=methods,
        views=list(args.views),
        seeds=list(range(args.seeds)),
        base_config=cfg,
        degrade=args.degrade,
        downscale=downscale,
        baseline=args.baseline,
        eval_every=args.eval_every,
        device=args.device,
        lpips_backbone=args.lpips_backbone,
        lpips_linear=args.lpips_linear,
        lpips_net=args.lpips_net,
        tau=args.tau,
        gt_points=None if args.gt_points is None else Path(args.gt_points),
        fscore=not args.no_fscore,
        fscore_icp=args.fscore_icp,
        progress=None if args.quiet else stderr_progress,
        report_only=args.report_only,
    )


def executor_from_args(args: argparse.Namespace, out: Path) -> Any:
    """The executor of ``--executor`` and its options (submitit's folder: ``OUT/submitit``)."""
    from ..bench.executors import LocalExecutor, RayExecutor, SubmititExecutor

    if args.executor == "slurm":
        return SubmititExecutor(
            folder=out / "submitit",
            cluster=None if args.slurm_cluster == "auto" else args.slurm_cluster,
            partition=args.partition,
            gpus_per_job=args.gpus_per_job,
            cpus_per_job=args.cpus_per_job,
            mem_gb=args.mem_gb,
            time_min=args.time_min,
            array_parallelism=args.array_parallelism,
        )
    if args.executor == "ray":
        return RayExecutor(
            address=args.ray_address, cpus_per_job=args.cpus_per_job, gpus_per_job=args.gpus_per_job
        )
    return LocalExecutor(jobs=args.jobs, threads=args.threads)


def _cmd_bench(args: argparse.Namespace) -> int:
    from ..bench.report import write_report
    from ..bench.suite import run_bench

    if args.threads is not None:
        if args.threads < 1:
            raise ConfigError(f"--threads: expected >= 1, got {args.threads}.", actual=args.threads)
        torch.set_num_threads(args.threads)
    settings = settings_from_args(args)
    result = run_bench(
        settings, executor_from_args(args, settings.out), retries=args.retries, per_task=args.jobs_per_task
    )
    path = write_report(result, result.get("_settings", settings))
    if result.get("pending"):
        print(f"bench: not finished, left out of the report: {', '.join(result['pending'])}")
    print(f"bench report: {path} (also index.html, results.json, PNG figures in {settings.out})")
    return 0
