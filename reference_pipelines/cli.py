"""``bi-flowgs``: the command line of the reference Bi-FlowGS pipeline.

Subcommands (one ``_add_<name>`` that declares the options and one ``_cmd_<name>`` that runs it; ``eval`` and
``bench`` plug in the same way):

- ``bi-flowgs demo``: the embedded demo scene, baseline (``--no-v2g``) and +V2G, then a table of PSNR, SSIM and
  depth error on the test views against ground truth.
- ``bi-flowgs train --data DIR --views 3 --out RUN [...]``: one co-refinement run into a run folder.
- ``bi-flowgs render --run RUN --data DIR --split test --out OUT``: per-view RGB / depth / alpha and a trajectory
  video from a finished (or checkpointed) run.

A run folder holds ``config.json`` (the pipeline config, the command's settings and the V2G config),
``checkpoint.pt`` (atomic), ``point_cloud.ply`` (standard 3DGS layout, the dataset's own frame), ``clips/`` (each
round's rendered and restored clips as mp4), ``log.jsonl`` (per-step records and events) and ``metrics.json`` (the
test views' scores, when the run finished).

Errors in the input (missing folders, bad splits, non-pinhole cameras, ``--device cuda`` without CUDA, ...) end the
command with exit status 2 and a one-line message naming the path or option.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError, DeviceError, V2GError

__all__ = ["build_parser", "main"]

RESTORER_HELP = "none | classical | oracle | g2v | MODULE:CALLABLE (a restorer factory)"


# -- shared set-up ------------------------------------------------------------------------------------------------
def _device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise DeviceError(
            "--device cuda: no CUDA device is available to PyTorch (torch.cuda.is_available() is False); use "
            "--device cpu, or install a CUDA build of torch and the 'cuda' extra (pip install 'v2g[cuda]').",
            expected="cuda", actual="cpu only",
        )
    return torch.device(name)


def _renderer(device: torch.device) -> Any:
    from .render import make_renderer

    return make_renderer("cuda" if device.type == "cuda" else "cpu")


def _load_scene(data: Path, views: int, downscale: float) -> tuple[Any, Any]:
    """Read the COLMAP scene, its split, and normalise it by the training cameras (sparse-view honest).

    ``data`` is a folder or the name of a generated scene (``demo``, ``orbit``, ``forward``; generated on first use).
    """
    from .data.colmap import read_colmap
    from .data.scene import normalize_scene
    from .data.splits import load_split
    from .demo_scene.scenes import resolve_data

    data = resolve_data(data)

    if not data.is_dir():
        raise ConfigError(f"--data: the scene folder {data} does not exist.", actual=str(data))
    if views < 1:
        raise ConfigError(f"--views: expected at least 1 training view, got {views}.", expected=">= 1", actual=views)
    scene = read_colmap(data, downscale=downscale)
    split = load_split(scene, views)
    if not split.test:
        raise ConfigError(f"--data: the split of {data} has no test views.", actual=split)
    return normalize_scene(scene, indices=split.train), split


def _restorer(name: str, oracle: str | None, scene: Any, args: argparse.Namespace | None = None) -> Any:
    from .restorers.registry import make_restorer

    if oracle is not None and name != "oracle":
        raise ConfigError(f"--oracle is only used with --restorer oracle (got --restorer {name}).", actual=name)
    if name == "g2v":
        from .g2v.restorer import G2VRestorer

        return G2VRestorer.from_cli_args(args if args is not None else argparse.Namespace())
    if name != "oracle":
        return make_restorer(name)
    if oracle is None:  # a scene may name its own oracle (the demo scene does)
        meta = scene.root / "scene.json"
        oracle = json.loads(meta.read_text()).get("oracle") if meta.is_file() else None
        if oracle is None:
            raise ConfigError(
                "--restorer oracle needs --oracle MODULE:CALLABLE (a function fn(K, w2c, height, width) -> (rgb, "
                f"depth) in the dataset's frame), and {scene.root} names none in a scene.json.",
                expected="--oracle MODULE:CALLABLE",
            )
    return make_restorer("oracle", oracle=oracle, normalization=scene.normalization)


def _families(names: list[str] | None) -> str | tuple[str, ...]:
    """``--families`` as the degrade module takes it; unknown names raise here, before any training."""
    from .restorers.degrade import parse_families

    if not names:
        return "motion"
    return parse_families(names[0] if len(names) == 1 else names)


def _pipeline_config(args: argparse.Namespace) -> Any:
    from .config import PipelineConfig

    cfg = PipelineConfig(seed=args.seed)
    cfg.loop.use_v2g = not args.no_v2g
    if getattr(args, "v2g_target_depth", None):
        cfg.loop.v2g_target_depth = args.v2g_target_depth
    if args.iterations is not None:
        cfg.set_total_iterations(args.iterations)
    return cfg


def _train_run(args: argparse.Namespace) -> dict[str, Any]:
    """Run one training job as configured by the train options; returns the test metrics."""
    from v2g import V2GConfig

    from .checkpoint import CHECKPOINT_NAME, atomic_write_text
    from .corefine import CoRefinement, evaluate_views

    device = _device(args.device)
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    if args.degrade < 0:
        raise ConfigError(f"--degrade: expected a level >= 0 (0 = none .. 1 = strong), got {args.degrade}.",
                          actual=args.degrade)
    out = Path(args.out)
    if (out / CHECKPOINT_NAME).is_file() and not args.resume:
        raise ConfigError(f"--out: {out} already holds a run (checkpoint.pt); pass --resume to continue it or choose "
                          "a new folder.", actual=str(out))
    scene, split = _load_scene(Path(args.data), args.views, args.downscale)
    cfg = _pipeline_config(args)
    restorer = _restorer(args.restorer, args.oracle, scene, args)
    v2g_cfg = V2GConfig(seed=args.seed)
    settings = {k: getattr(args, k) for k in ("data", "views", "restorer", "oracle", "degrade", "downscale",
                                              "device", "seed", "no_v2g", "iterations")}
    settings["train_names"] = [scene.names[i] for i in split.train]
    settings["test_names"] = [scene.names[i] for i in split.test]
    config = {"pipeline": cfg.to_dict(), "run": settings, "v2g": v2g_cfg.to_dict()}
    out.mkdir(parents=True, exist_ok=True)
    if args.resume and (out / "config.json").is_file():
        old = json.loads((out / "config.json").read_text())
        if old != json.loads(json.dumps(config)):
            raise ConfigError(f"--resume: {out}/config.json was written with other settings; resume with the same "
                              "options or start a new --out folder.", expected=old.get("run"), actual=settings)
    atomic_write_text(out / "config.json", json.dumps(config, indent=1))
    run = CoRefinement(scene, split.train, cfg, _renderer(device), restorer, out, device=device,
                       degrade=args.degrade, families=_families(args.families), v2g_config=v2g_cfg,
                       progress=not args.quiet)
    if args.resume:
        run.resume()
    start = time.perf_counter()
    run.run()
    metrics = {**evaluate_views(run.trainer, scene, split.test), "seconds": time.perf_counter() - start,
               "restorer": args.restorer, "oracle": args.restorer == "oracle", "degrade": args.degrade,
               "v2g": not args.no_v2g, "init": run.init_method, "gaussians": len(run.trainer.model)}
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1))
    return metrics


# -- train --------------------------------------------------------------------------------------------------------
def _add_train_options(p: argparse.ArgumentParser, *, data_required: bool = True) -> None:
    p.add_argument("--data", required=data_required, help="scene folder in the COLMAP layout (images/, sparse/0) or a generated scene: demo, orbit, forward")
    p.add_argument("--views", type=int, default=3, help="training views (split.json train_<views>, else default)")
    p.add_argument("--no-v2g", action="store_true", help="the identical pipeline without the V2G term (ablation)")
    p.add_argument("--restorer", default="classical", help=RESTORER_HELP + " (default: classical)")
    p.add_argument("--oracle", default=None, metavar="M:F",
                   help="scene oracle for --restorer oracle: fn(K, w2c, height, width) -> (rgb, depth)")
    p.add_argument("--degrade", type=float, default=0.0, metavar="L",
                   help="simulated restoration artefacts after the restorer, 0 = none .. 1 = strong")
    p.add_argument("--families", nargs="+", default=None, metavar="F",
                   help="artefact families of --degrade: texture hallucination swim pose_drift flicker blur, 'motion' "
                        "(the motion-preserving ones, default) or 'all'")
    p.add_argument("--iterations", type=int, default=None, metavar="N",
                   help="total training steps (the schedule stretches to fit; default: the config's 1500)")
    p.add_argument("--downscale", type=float, default=2.0, metavar="F", help="divide the image size by F (>= 1)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--v2g-target-depth", choices=("render", "cached"), default=None,
                   help="V2G's occlusion-mask depth: a fresh no-grad render, or the frame's latest render (no extra "
                        "render); default: the config's")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    from .g2v.restorer import add_cli_args as add_g2v_args  # light: diffusers is imported only when G2V runs

    add_g2v_args(p)


def _add_train(sub: Any) -> None:
    p = sub.add_parser("train", help="train one sparse-view run (co-refinement loop)")
    _add_train_options(p)
    p.add_argument("--out", required=True, help="the run folder")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    metrics = _train_run(args)
    print(json.dumps(metrics, indent=1))
    return 0


# -- render -------------------------------------------------------------------------------------------------------
def _add_render(sub: Any) -> None:
    p = sub.add_parser("render", help="render a run's views (rgb png, depth/alpha npy) and a trajectory mp4")
    p.add_argument("--run", required=True, help="a run folder written by `bi-flowgs train`")
    p.add_argument("--data", required=True, help="the run's scene folder")
    p.add_argument("--split", choices=("test", "train", "all"), default="test")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", type=int, default=60, help="frames of the trajectory video (0: none)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from .checkpoint import CHECKPOINT_NAME, load_checkpoint
    from .config import PipelineConfig
    from .corefine import write_mp4
    from .gaussians import GaussianModel
    from .trainer import SceneTrainer
    from .trajectories import ellipse_trajectory

    run_dir = Path(args.run)
    if not (run_dir / "config.json").is_file():
        raise ConfigError(f"--run: {run_dir} is not a run folder (no config.json).", actual=str(run_dir))
    device = _device(args.device)
    config = json.loads((run_dir / "config.json").read_text())
    settings = config["run"]
    scene, split = _load_scene(Path(args.data), int(settings["views"]), float(settings["downscale"]))
    if [scene.names[i] for i in split.train] != settings["train_names"]:
        raise ConfigError(f"--data: {args.data} does not have the training views the run was trained on "
                          f"({settings['train_names']}).", expected=settings["train_names"],
                          actual=[scene.names[i] for i in split.train])
    cfg = PipelineConfig.from_dict(config["pipeline"])
    ck = load_checkpoint(run_dir / CHECKPOINT_NAME)["trainer"]
    model = GaussianModel(ck["params"], sh_degree=ck["sh_degree"])
    trainer = SceneTrainer(model, cfg, _renderer(device), ck["scene_extent"], device)
    trainer.step = int(ck["step"])  # the SH degree in use at the end of training
    indices = {"test": split.test, "train": split.train, "all": list(range(len(scene)))}[args.split]
    out = Path(args.out)
    for sub in ("rgb", "depth", "alpha"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    to_dataset = scene.normalization.depth_to_dataset if scene.normalization is not None else (lambda d: d)
    for i in indices:
        r = trainer.render_chunked(scene.K[i:i + 1], scene.w2c[i:i + 1], scene.width, scene.height)
        stem = Path(scene.names[i]).stem
        rgb = (r.rgb[0].clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)
        cv2.imwrite(str(out / "rgb" / f"{stem}.png"), rgb[..., ::-1])
        np.save(out / "depth" / f"{stem}.npy", to_dataset(r.depth[0, 0]).cpu().numpy().astype(np.float32))
        np.save(out / "alpha" / f"{stem}.npy", r.alpha[0, 0].cpu().numpy().astype(np.float32))
    if args.frames > 0 and len(split.train) >= 2:
        traj = ellipse_trajectory(scene.K[split.train].double(), scene.w2c[split.train].double(), args.frames)
        r = trainer.render_chunked(traj.K.float(), traj.w2c.float(), scene.width, scene.height)
        write_mp4(out / "trajectory.mp4", r.rgb, fps=15)
    print(f"rendered {len(indices)} {args.split} view(s) into {out}")
    return 0


# -- demo ---------------------------------------------------------------------------------------------------------
def _add_demo(sub: Any) -> None:
    p = sub.add_parser("demo", help="baseline vs +V2G on the embedded demo scene, with a results table")
    p.add_argument("--out", default="bi-flowgs-demo", help="folder for the two runs (default: ./bi-flowgs-demo)")
    p.add_argument("--restorer", default="oracle", help=RESTORER_HELP + " (default: oracle, labelled as such)")
    p.add_argument("--degrade", type=float, default=0.5, metavar="L",
                   help="simulated restoration artefacts (default 0.5): the situation V2G is designed for")
    p.add_argument("--iterations", type=int, default=600, metavar="N",
                   help="total steps per run (default 600: the train schedule compressed to fit ~10 min on 2 cores)")
    p.add_argument("--downscale", type=float, default=2.0, metavar="F")
    p.add_argument("--views", type=int, default=3)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sequential", action="store_true",
                   help="run the two trainings one after the other in this process (default on CPU: in parallel, "
                        "one thread each; always sequential with --device cuda)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_demo)


def _demo_train_argv(args: argparse.Namespace, data: Path, out: Path, no_v2g: bool) -> list[str]:
    argv = ["train", "--data", str(data), "--views", str(args.views), "--out", str(out), "--restorer", args.restorer,
            "--degrade", str(args.degrade), "--downscale", str(args.downscale), "--device", args.device,
            "--seed", str(args.seed)]
    if args.iterations is not None:
        argv += ["--iterations", str(args.iterations)]
    if no_v2g:
        argv.append("--no-v2g")
    if (out / "checkpoint.pt").is_file():
        argv.append("--resume")  # a finished or interrupted demo continues instead of failing
    return argv


def _run_parallel(jobs: dict[str, list[str]], outs: dict[str, Path], total: int, quiet: bool) -> None:
    """Run ``bi-flowgs train`` jobs as child processes (one torch thread each); one progress bar over both logs."""
    import subprocess

    procs = {}
    for name, argv in jobs.items():
        outs[name].mkdir(parents=True, exist_ok=True)
        log = open(outs[name] / "stdout.txt", "w", encoding="utf-8")  # noqa: SIM115 - closed in the finally below
        procs[name] = (subprocess.Popen([*child_command(), *argv, "--quiet", "--threads", "1"],
                                        stdout=log, stderr=subprocess.STDOUT), log)
    bar = None
    if not quiet:
        from tqdm import tqdm

        bar = tqdm(total=total * len(jobs), desc="demo (" + " + ".join(jobs) + ")", dynamic_ncols=True)
    try:
        while any(p.poll() is None for p, _ in procs.values()):
            time.sleep(2.0)
            if bar is not None:
                done = sum(_last_step(outs[n]) for n in jobs)
                bar.update(max(0, done - bar.n))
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
            raise ConfigError(f"demo: the {name} run failed (exit status {p.returncode}); its output ends with:\n{tail}")


def child_command() -> list[str]:
    """The command line that starts ``bi-flowgs`` in a child process, immune to its working directory.

    ``python -m`` and ``python -c`` put the working directory first on ``sys.path``, so a folder named ``v2g`` there
    (a run folder, a checkout) would shadow the installed package. The child drops that entry before importing.
    """
    code = ("import sys; sys.path[:] = [p for p in sys.path if p not in ('', '.')]; "
            "from v2g.reference_pipelines.cli import main; raise SystemExit(main(sys.argv[1:]))")
    return [sys.executable, "-c", code]


def _last_step(run: Path) -> int:
    log = run / "log.jsonl"
    if not log.is_file():
        return 0
    lines = log.read_text(encoding="utf-8").strip().splitlines()
    return int(json.loads(lines[-1]).get("step", 0)) + 1 if lines else 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo_scene.generate import ensure_demo_scene

    _device(args.device)
    data = ensure_demo_scene()
    outs = {"baseline": Path(args.out) / "baseline", "+V2G": Path(args.out) / "with_flow_distillation"}
    jobs = {name: _demo_train_argv(args, data, out, name == "baseline") for name, out in outs.items()}
    start = time.perf_counter()
    if args.sequential or args.device == "cuda":
        for name, argv in jobs.items():
            train_args = build_parser().parse_args(argv + (["--quiet"] if args.quiet else []))
            _train_run(train_args)
    else:
        total = _pipeline_config(build_parser().parse_args(jobs["baseline"])).total_iterations
        _run_parallel(jobs, outs, total, args.quiet)
    rows = [(name, json.loads((out / "metrics.json").read_text())) for name, out in outs.items()]
    label = args.restorer + (f" + degrade {args.degrade:g}" if args.degrade > 0 else "")
    print(f"\nbi-flowgs demo: {args.views} views, restorer {label}"
          + (" (a ground-truth oracle: an upper bound, not a real restorer)" if args.restorer == "oracle" else ""))
    print(f"{'method':<10} {'PSNR':>7} {'SSIM':>7} {'AbsRel':>8} {'coverage':>9} {'train s':>8}")
    for name, m in rows:
        print(f"{name:<10} {m['psnr']:7.2f} {m['ssim']:7.4f} {m.get('depth_abs_rel', float('nan')):8.4f} "
              f"{m.get('depth_coverage', float('nan')):9.3f} {m['seconds']:8.0f}")
    print(f"(the demo scene's {int(rows[0][1]['views'])} test views; depth AbsRel against exact ground-truth depth "
          f"where the render's alpha > 0.05; wall time {time.perf_counter() - start:.0f} s; runs in {args.out})")
    return 0


# -- entry point --------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The ``bi-flowgs`` argument parser (one subparser per subcommand)."""
    parser = argparse.ArgumentParser(prog="bi-flowgs", description="Reference Bi-FlowGS pipeline: sparse-view 3DGS "
                                     "+ restorer + V2G co-refinement.")
    from .bench import add_bench_parser
    from .evaluate import add_eval_parser

    sub = parser.add_subparsers(dest="command", required=True, metavar="{demo,train,render,eval,bench}")
    _add_demo(sub)
    _add_train(sub)
    _add_render(sub)
    add_eval_parser(sub)
    add_bench_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``bi-flowgs``; returns the exit status (0 ok, 2 bad input; argparse usage errors also exit 2)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except V2GError as e:
        print(f"bi-flowgs {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
