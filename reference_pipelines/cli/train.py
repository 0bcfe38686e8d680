"""``bi-flowgs train --data DIR --views 3 --out RUN [...]``: one co-refinement run into a run folder (see
:mod:`..runs` for what the folder holds)."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError

from ..data.arguments import add_data_arguments, read_options
from ..restorers.oracle import oracle_scale
from ..session import RESTORER_HELP, families, load_scene, make_device, make_renderer_for, make_restorer_for

__all__ = [
    "add_train_options",
    "add_train_parser",
    "check_options",
    "parse_train_argv",
    "pipeline_config",
    "train_run",
]


def pipeline_config(args: argparse.Namespace) -> Any:
    from ..config import PipelineConfig

    cfg = PipelineConfig(seed=args.seed)
    cfg.loop.use_v2g = not args.no_v2g
    if getattr(args, "v2g_target_depth", None):
        cfg.loop.v2g_target_depth = args.v2g_target_depth
    if args.iterations is not None:
        cfg.set_total_iterations(args.iterations)
    return cfg


#: ``--seed``: a 32-bit seed (the pipeline derives its generators' seeds from it).
MAX_SEED = 2**32 - 1
#: ``--downscale``: at most this factor (a larger one leaves too few pixels to train or evaluate on).
MAX_DOWNSCALE = 32.0


def check_options(args: argparse.Namespace) -> None:
    """The ranges of the train (and demo) options, checked before anything is read or written.

    Raises:
        ConfigError: naming the option, its range and the value.
    """

    def bad(option: str, expected: str, value: object) -> ConfigError:
        return ConfigError(f"{option}: expected {expected}, got {value}.", expected=expected, actual=value)

    if not math.isfinite(args.degrade) or not 0.0 <= args.degrade <= 1.0:
        raise bad("--degrade", "a level in [0, 1] (0 = none .. 1 = strong)", args.degrade)
    if not math.isfinite(args.downscale) or not 1.0 <= args.downscale <= MAX_DOWNSCALE:
        raise bad("--downscale", f"a factor in [1, {MAX_DOWNSCALE:g}]", args.downscale)
    if not 0 <= args.seed <= MAX_SEED:
        raise bad("--seed", f"an integer in [0, 2**32 - 1 = {MAX_SEED}]", args.seed)
    if args.views < 1:
        raise bad("--views", "at least 1 training view", args.views)
    if getattr(args, "threads", None) is not None and args.threads < 1:
        raise bad("--threads", "at least 1 thread", args.threads)
    if getattr(args, "iterations", None) is not None and args.iterations < 1:
        raise bad("--iterations", "at least 1 step", args.iterations)


def train_run(args: argparse.Namespace) -> dict[str, Any]:
    """Run one training job as configured by the train options into the run folder ``--out``; returns the test
    metrics (also written to ``metrics.json``).

    ``--resume`` continues from the folder's last checkpoint; a folder with no checkpoint yet (killed before the
    first) starts anew. ``seconds`` in the metrics adds up the training time of every session.
    """
    from v2g import V2GConfig

    from ..evaluate.views import evaluate_views
    from ..loop.corefine import CoRefinement
    from ..runs import METRICS_NAME, RunFolder

    check_options(args)
    device = make_device(args.device)
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    folder = RunFolder(Path(args.out))
    scene, split = load_scene(Path(args.data), args.views, args.downscale, **read_options(args))
    cfg = pipeline_config(args)
    restorer = make_restorer_for(args.restorer, args.oracle, scene, args)
    v2g_cfg = V2GConfig(seed=args.seed)
    settings = {
        k: getattr(args, k)
        for k in (
            "data",
            "views",
            "restorer",
            "oracle",
            "degrade",
            "downscale",
            "device",
            "seed",
            "no_v2g",
            "iterations",
        )
    }
    if getattr(args, "depth_scale", None) is not None:  # recorded only when given: older runs still resume
        settings["depth_scale"] = args.depth_scale
    settings["train_names"] = [scene.names[i] for i in split.train]
    settings["test_names"] = [scene.names[i] for i in split.test]
    config = {"pipeline": cfg.to_dict(), "run": settings, "v2g": v2g_cfg.to_dict()}
    resume = bool(args.resume) and folder.checkpoint_path.is_file()
    if args.resume and not resume:  # killed before its first checkpoint: nothing to continue, start anew
        folder.clear()
    folder.start(config, resume=resume)
    before = folder.read_metrics() if resume else None
    run = CoRefinement(
        scene,
        split.train,
        cfg,
        make_renderer_for(device),
        restorer,
        folder.path,
        device=device,
        degrade=args.degrade,
        families=families(args.families),
        v2g_config=v2g_cfg,
        progress=not args.quiet,
        eval_views=split.test,
        score_views=evaluate_views,
        viewer_layout=bool(getattr(args, "viewer_layout", False)),
    )
    if resume:
        run.resume()
    start = time.perf_counter()
    run.run()
    seconds = (
        time.perf_counter() - start + (float(before["seconds"]) if before and "seconds" in before else 0.0)
    )
    metrics = {
        **evaluate_views(run.trainer, scene, split.test),
        "seconds": seconds,
        "restorer": args.restorer,
        "oracle": oracle_scale(args.restorer) is not None,
        "degrade": args.degrade,
        "v2g": not args.no_v2g,
        "init": run.init_method,
        "gaussians": len(run.trainer.model),
    }
    folder.write_json(METRICS_NAME, metrics)
    return metrics


# -- train --------------------------------------------------------------------------------------------------------
def add_train_options(p: argparse.ArgumentParser, *, data_required: bool = True) -> None:
    p.add_argument(
        "--data",
        required=data_required,
        help="scene folder in the COLMAP layout (images/, sparse/0) or a generated scene: demo, orbit, forward",
    )
    p.add_argument(
        "--views", type=int, default=3, help="training views (split.json train_<views>, else default)"
    )
    p.add_argument(
        "--no-v2g", action="store_true", help="the identical pipeline without the V2G term (ablation)"
    )
    p.add_argument("--restorer", default="classical", help=RESTORER_HELP + " (default: classical)")
    p.add_argument(
        "--oracle",
        default=None,
        metavar="M:F",
        help="scene oracle for --restorer oracle: fn(K, w2c, height, width) -> (rgb, depth)",
    )
    p.add_argument(
        "--degrade",
        type=float,
        default=0.0,
        metavar="L",
        help="simulated restoration artefacts after the restorer, in [0, 1]: 0 = none .. 1 = strong",
    )
    p.add_argument(
        "--families",
        nargs="+",
        default=None,
        metavar="F",
        help="artefact families of --degrade: texture hallucination swim pose_drift flicker blur, 'motion' "
        "(the motion-preserving ones, default) or 'all'",
    )
    p.add_argument(
        "--iterations",
        type=int,
        default=None,
        metavar="N",
        help="total training steps (the schedule stretches to fit; default: the config's 1500)",
    )
    p.add_argument(
        "--downscale", type=float, default=2.0, metavar="F", help="divide the image size by F, in [1, 32]"
    )
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--seed", type=int, default=0, help="the seed, in [0, 2**32 - 1]")
    p.add_argument(
        "--v2g-target-depth",
        choices=("render", "cached"),
        default=None,
        help="V2G's occlusion-mask depth: a fresh no-grad render, or the frame's latest render (no extra "
        "render); default: the config's",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument(
        "--viewer-layout",
        action="store_true",
        help="also write graphdeco's point_cloud/iteration_N/point_cloud.ply, cameras.json and cfg_args "
        "(SIBR, SuperSplat)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--threads", type=int, default=None, help="torch intra-op threads, >= 1 (default: torch's choice)"
    )
    add_data_arguments(p)  # --depth-scale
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
