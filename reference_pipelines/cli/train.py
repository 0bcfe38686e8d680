"""``bi-flowgs train --data DIR --views 3 --out RUN [...]``: one co-refinement run into a run folder (see
:mod:`..runs` for what the folder holds)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError

from ..session import RESTORER_HELP, families, load_scene, make_device, make_renderer_for, make_restorer_for

__all__ = ["add_train_options", "add_train_parser", "parse_train_argv", "pipeline_config", "train_run"]


def pipeline_config(args: argparse.Namespace) -> Any:
    from ..config import PipelineConfig

    cfg = PipelineConfig(seed=args.seed)
    cfg.loop.use_v2g = not args.no_v2g
    if getattr(args, "v2g_target_depth", None):
        cfg.loop.v2g_target_depth = args.v2g_target_depth
    if args.iterations is not None:
        cfg.set_total_iterations(args.iterations)
    return cfg


def train_run(args: argparse.Namespace) -> dict[str, Any]:
    """Run one training job as configured by the train options; returns the test metrics."""
    from v2g import V2GConfig

    from ..gs.checkpoint import CHECKPOINT_NAME, atomic_write_text
    from ..loop.corefine import CoRefinement, evaluate_views

    device = make_device(args.device)
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    if args.degrade < 0:
        raise ConfigError(f"--degrade: expected a level >= 0 (0 = none .. 1 = strong), got {args.degrade}.",
                          actual=args.degrade)
    out = Path(args.out)
    if (out / CHECKPOINT_NAME).is_file() and not args.resume:
        raise ConfigError(f"--out: {out} already holds a run (checkpoint.pt); pass --resume to continue it or choose "
                          "a new folder.", actual=str(out))
    scene, split = load_scene(Path(args.data), args.views, args.downscale)
    cfg = pipeline_config(args)
    restorer = make_restorer_for(args.restorer, args.oracle, scene, args)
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
    run = CoRefinement(scene, split.train, cfg, make_renderer_for(device), restorer, out, device=device,
                       degrade=args.degrade, families=families(args.families), v2g_config=v2g_cfg,
                       progress=not args.quiet, eval_views=split.test,
                       viewer_layout=bool(getattr(args, "viewer_layout", False)))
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
def add_train_options(p: argparse.ArgumentParser, *, data_required: bool = True) -> None:
    p.add_argument("--data", required=data_required, help="scene folder in the COLMAP layout (images/, sparse/0)")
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
    p.add_argument("--viewer-layout", action="store_true",
                   help="also write graphdeco's point_cloud/iteration_N/point_cloud.ply, cameras.json and cfg_args "
                        "(SIBR, SuperSplat)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    from ..g2v.restorer import add_cli_args as add_g2v_args  # light: diffusers is imported only when G2V runs

    add_g2v_args(p)


def add_train_parser(sub: Any) -> None:
    p = sub.add_parser("train", help="train one sparse-view run (co-refinement loop)")
    add_train_options(p)
    p.add_argument("--out", required=True, help="the run folder")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    metrics = train_run(args)
    print(json.dumps(metrics, indent=1))
    return 0


def parse_train_argv(argv: list[str]) -> argparse.Namespace:
    """Parse ``["train", ...]`` as ``bi-flowgs`` would (the demo's runs)."""
    parser = argparse.ArgumentParser(prog="bi-flowgs")
    add_train_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)
