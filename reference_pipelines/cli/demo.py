"""``bi-flowgs demo``: the embedded demo scene, baseline (``--no-v2g``) and +V2G, then a table of PSNR, SSIM and
depth error on the test views against ground truth, and ``comparison.png``: ground truth, baseline and +V2G side by
side (RGB, depth, depth error) on the first test view."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from v2g.errors import ConfigError

from ..config import PRESETS
from ..runs import RUN_FILES
from ..session import RESTORER_HELP, make_device
from .config_options import add_config_options, given_argv
from .resolve import resolve_train
from .train import check_options, parse_train_argv, train_run

__all__ = ["add_demo_parser", "child_command"]


def add_demo_parser(sub: Any) -> None:
    """Register ``bi-flowgs demo`` on an ``argparse`` subparsers object."""
    p = sub.add_parser("demo", help="baseline vs +V2G on the embedded demo scene, with a results table")
    p.add_argument(
        "--out", default="bi-flowgs-demo", help="folder for the two runs (default: ./bi-flowgs-demo)"
    )
    p.add_argument(
        "--restorer", default="oracle", help=RESTORER_HELP + " (default: oracle, labelled as such)"
    )
    p.add_argument(
        "--degrade",
        type=float,
        default=0.5,
        metavar="L",
        help="simulated restoration artefacts in [0, 1] (default 0.5): the situation V2G is designed for",
    )
    p.add_argument(
        "--iterations",
        type=int,
        default=600,
        metavar="N",
        help="total steps per run (default 600: the train schedule compressed so that the demo takes "
        "2 min 34 s on an idle 2-core machine, scene generation included; measured 2026-12-17)",
    )
    p.add_argument(
        "--downscale", type=float, default=None, metavar="F", help="default: the preset's (cpu 2, paper 1)"
    )
    p.add_argument("--views", type=int, default=3)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--sequential",
        action="store_true",
        help="run the two trainings one after the other in this process (default on CPU: in parallel, "
        "one thread each; always sequential with --device cuda)",
    )
    p.add_argument("--quiet", action="store_true")
    p.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="the runs' starting point (see `bi-flowgs train --help`; default: cpu)",
    )
    # both runs get the same settings; only the V2G switch differs, so it is not an option here
    add_config_options(p, exclude=("loop.use_v2g",))
    p.set_defaults(func=_cmd_demo)


def _demo_train_argv(args: argparse.Namespace, data: Path, out: Path, no_v2g: bool) -> list[str]:
    argv = [
        "train",
        "--data",
        str(data),
        "--views",
        str(args.views),
        "--out",
        str(out),
        "--restorer",
        args.restorer,
        "--degrade",
        str(args.degrade),
        "--device",
        args.device,
        "--seed",
        str(args.seed),
    ]
    if args.downscale is not None:
        argv += ["--downscale", str(args.downscale)]
    if args.preset is not None:
        argv += ["--preset", args.preset]
    argv += given_argv(args)
    if args.iterations is not None:
        argv += ["--iterations", str(args.iterations)]
    if no_v2g:
        argv.append("--no-v2g")
    if any((out / name).exists() for name in RUN_FILES):
        argv.append("--resume")  # a finished or interrupted demo continues (or restarts) instead of failing
    return argv


def _run_parallel(jobs: dict[str, list[str]], outs: dict[str, Path], total: int, quiet: bool) -> None:
    """Run ``bi-flowgs train`` jobs as child processes (one torch thread each); one progress bar over both logs."""
    import subprocess

    procs = {}
    for name, argv in jobs.items():
        outs[name].mkdir(parents=True, exist_ok=True)
        log = open(outs[name] / "stdout.txt", "w", encoding="utf-8")  # noqa: SIM115 - closed in the finally below
        procs[name] = (
            subprocess.Popen(
                [*child_command(), *argv, "--quiet", "--threads", "1"], stdout=log, stderr=subprocess.STDOUT
            ),
            log,
        )
    bar = None
    if not quiet:
        from tqdm import tqdm

        bar = tqdm(total=total * len(jobs), desc="demo (" + " + ".join(jobs) + ")", dynamic_ncols=True)
    try:
        while any(p.poll() is None for p, _ in procs.values()):
            time.sleep(2.0)
            if bar is not None:
                done = sum(_last_step(outs[n], total) for n in jobs)
                bar.update(max(0, done - bar.n))
        if bar is not None and all(p.returncode == 0 for p, _ in procs.values()):
            bar.update(
                max(0, bar.total - bar.n)
            )  # the last steps are not logged (log_every): finished runs are 100 %
    finally:
        if bar is not None:
            bar.close()
        for p, log in procs.values():
            if p.poll() is None:
                p.terminate()
            log.close()
    for name, (p, _) in procs.items():
        if p.returncode != 0:
            tail = (outs[name] / "stdout.txt").read_text(encoding="utf-8")[-2000:]
            raise ConfigError(
                f"demo: the {name} run failed (exit status {p.returncode}); its output ends with:\n{tail}"
            )


def child_command() -> list[str]:
    """The command line that starts ``bi-flowgs`` in a child process, immune to its working directory.

    ``python -m`` and ``python -c`` put the working directory first on ``sys.path``, so a folder named ``v2g`` there
    (a run folder, a checkout) would shadow the installed package. The child drops that entry before importing.
    """
    code = (
        "import sys; sys.path[:] = [p for p in sys.path if p not in ('', '.')]; "
        "from v2g.reference_pipelines.cli import main; raise SystemExit(main(sys.argv[1:]))"
    )
    return [sys.executable, "-c", code]


def _last_step(run: Path, total: int) -> int:
    """Steps done by a child run: ``total`` once it wrote ``metrics.json``, else the last logged step + 1."""
    if (run / "metrics.json").is_file():
        return total
    log = run / "log.jsonl"
    if not log.is_file():
        return 0
    for line in reversed(log.read_text(encoding="utf-8", errors="replace").strip().splitlines()):
        try:  # the child may be writing the last line right now
            return int(json.loads(line).get("step", 0)) + 1
        except (ValueError, AttributeError):
            continue
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from ..demo_scene.generate import ensure_demo_scene

    check_options(args)
    make_device(args.device)
    data = ensure_demo_scene()
    outs = {"baseline": Path(args.out) / "baseline", "+V2G": Path(args.out) / "with_flow_distillation"}
    jobs = {name: _demo_train_argv(args, data, out, name == "baseline") for name, out in outs.items()}
    # every setting of both runs is checked here, before either starts or writes
    plans = {name: resolve_train(parse_train_argv(argv)) for name, argv in jobs.items()}
    start = time.perf_counter()
    if args.sequential or args.device == "cuda":
        for name, argv in jobs.items():
            train_args = parse_train_argv(argv + (["--quiet"] if args.quiet else []))
            train_run(train_args)
    else:
        _run_parallel(jobs, outs, plans["baseline"].cfg.total_iterations, args.quiet)
    rows = [(name, json.loads((out / "metrics.json").read_text())) for name, out in outs.items()]
    label = args.restorer + (f" + degrade {args.degrade:g}" if args.degrade > 0 else "")
    print(
        f"\nbi-flowgs demo: {args.views} views, restorer {label}"
        + (
            " (a ground-truth oracle: an upper bound, not a real restorer)"
            if args.restorer == "oracle"
            else ""
        )
    )
    print(f"{'method':<10} {'PSNR':>7} {'SSIM':>7} {'AbsRel':>8} {'coverage':>9} {'train s':>8}")
    for name, m in rows:
        print(
            f"{name:<10} {m['psnr']:7.2f} {m['ssim']:7.4f} {m.get('depth_abs_rel', float('nan')):8.4f} "
            f"{m.get('depth_coverage', float('nan')):9.3f} {m['seconds']:8.0f}"
        )
    figure = _write_comparison(outs, data, args, label)
    print(
        f"(the demo scene's {int(rows[0][1]['views'])} test views; depth AbsRel against exact ground-truth depth "
        f"where the render's alpha > 0.05; wall time {time.perf_counter() - start:.0f} s; runs in {args.out})"
    )
    print(f"side-by-side figure (ground truth, baseline, +V2G): {figure}")
    return 0


def _write_comparison(outs: dict[str, Path], data: Path, args: argparse.Namespace, label: str) -> Path:
    """``OUT/comparison.png``: ground truth and both runs on the first test view (:mod:`..viz.compare`)."""
    from ..evaluate.views import EvalScene, render_views
    from ..runs import RunFolder
    from ..viz.compare import write_comparison_figure

    runs = {name: RunFolder(out).load(data, args.device) for name, out in outs.items()}
    first = next(iter(runs.values()))
    view = first.split.test[:1]  # the same split in both runs (same scene, views and seed)
    ev = EvalScene.from_scene(first.scene, view)
    methods = {}
    for name, run in runs.items():
        r = render_views(run.trainer, run.scene, view)
        methods[name] = {"rgb": r.rgb[0], "depth": r.depth[0, 0], "alpha": r.alpha[0, 0]}
    path = Path(args.out) / "comparison.png"
    write_comparison_figure(
        path,
        ev.images[0],
        None if ev.depth_gt is None else ev.depth_gt[0, 0],
        methods,
        title=f"demo, test view {ev.names[0]}, {args.views} training views, restorer {label}",
    )
    return path
