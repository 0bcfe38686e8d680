"""``bi-flowgs train --data DIR --views 3 --out RUN [...]``: one co-refinement run into a run folder (see
:mod:`..runs` for what the folder holds).

Every field of the pipeline config and of :class:`v2g.V2GConfig` is an option (``--densify.max-gaussians 50000``,
``--v2g.lambda-v2g 0.028``: :mod:`.config_options`); ``--preset cpu|paper`` picks the starting point and ``--config
RUN/config.json`` reuses a run's settings. The precedence (preset < ``--config`` < options) and the ``--resume`` rule
are in :mod:`.resolve`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError

from ..config import PRESETS
from ..data.arguments import add_data_arguments, read_options
from ..restorers.oracle import oracle_scale
from ..session import (
    RESTORER_HELP,
    load_scene,
    make_device,
    make_renderer_for,
    make_restorer_for,
    make_teacher,
    parse_min_width,
)
from .config_options import add_config_options
from .resolve import MAX_DOWNSCALE, MAX_SEED, NO_WIDTH, check_options, resolve_train

__all__ = [
    "MAX_DOWNSCALE",
    "MAX_SEED",
    "TRAIN_EPILOG",
    "add_train_options",
    "add_train_parser",
    "check_options",
    "parse_train_argv",
    "pipeline_config",
    "train_run",
]


def pipeline_config(args: argparse.Namespace) -> Any:
    """The :class:`~..config.PipelineConfig` that parsed ``train`` arguments ask for (see :mod:`.resolve`)."""
    return resolve_train(args).cfg


def train_run(args: argparse.Namespace) -> dict[str, Any]:
    """Run one training job as configured by the train options into the run folder ``--out``; returns the test
    metrics (also written to ``metrics.json``).

    Every setting is resolved and checked first (:func:`.resolve.resolve_train`): nothing is written before the
    options, the config file and the artefact families are valid, the device exists and the scene and restorer
    load. ``--resume`` continues from the folder's last checkpoint with the saved settings; a folder with no
    checkpoint yet (killed before the first) starts anew. ``seconds`` in the metrics adds up the training time of
    every session.
    """
    from ..evaluate.views import evaluate_views
    from ..loop.corefine import CoRefinement
    from ..runs import METRICS_NAME, RunFolder

    plan = resolve_train(args)
    opts, cfg, v2g_cfg = plan.options, plan.cfg, plan.v2g
    device = make_device(opts.device)
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    folder = RunFolder(Path(args.out))
    scene, split = load_scene(Path(opts.data), opts.views, opts.downscale, **read_options(opts))
    restorer = make_restorer_for(opts.restorer, opts.oracle, scene, opts)
    settings = plan.run_settings([scene.names[i] for i in split.train], [scene.names[i] for i in split.test])
    config = {"pipeline": cfg.to_dict(), "run": settings, "v2g": v2g_cfg.to_dict()}
    resume = plan.resume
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
        degrade=opts.degrade,
        families=plan.families,
        v2g_config=v2g_cfg,
        teacher=make_teacher(opts.dis_preset, opts.dis_min_width),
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
        "restorer": opts.restorer,
        "oracle": oracle_scale(opts.restorer) is not None,
        "degrade": opts.degrade,
        "v2g": cfg.loop.use_v2g,
        "init": run.init_method,
        "gaussians": len(run.trainer.model),
    }
    folder.write_json(METRICS_NAME, metrics)
    return metrics


# -- train --------------------------------------------------------------------------------------------------------
TRAIN_EPILOG = """\
every setting of the pipeline and of the V2G regularizer is an option, named --SECTION.FIELD with the field's
underscores as hyphens (sections init, optim, densify, loop: PipelineConfig; v2g: v2g.V2GConfig), e.g.
  --densify.max-gaussians 50000 --loop.clip-frames 25 --loop.background 1 1 1 --v2g.lambda-v2g 0.028
  --v2g.reference-width none --loop.use-v2g false
the groups above list them with their defaults and the paper preset's values.

precedence, lowest first: the cpu preset's defaults < the saved config.json (with --resume) < --preset NAME <
--config FILE < --iterations N (rescales the schedule) < the options given.
--preset paper: the paper's GPU settings (30k steps, 7k initial; no Gaussian cap; 49-frame clips; full resolution).
--config RUN/config.json reuses a run's settings, the run's data, views and restorer included.
--resume alone continues the run in --out with its saved settings; an option that disagrees with them is an error
naming it. docs/pipeline.md has the presets table.
"""


def add_train_options(p: argparse.ArgumentParser) -> None:
    """The options of ``train`` (and of the demo's runs): the run's, ``--preset``, ``--config`` and one per config
    field. Options whose value can come from a preset, a config file or a saved run default to None (not given)."""
    p.add_argument(
        "--data",
        default=None,
        help="scene folder in the COLMAP layout (images/, sparse/0) or a generated scene: demo, orbit, forward "
        "(required unless --config or --resume names it)",
    )
    p.add_argument(
        "--views",
        type=int,
        default=None,
        help="training views (split.json train_<views>, else default; default 3)",
    )
    p.add_argument(
        "--no-v2g",
        action="store_true",
        default=None,
        help="the identical pipeline without the V2G term (ablation; = --loop.use-v2g false)",
    )
    p.add_argument("--restorer", default=None, help=RESTORER_HELP + " (default: classical)")
    p.add_argument(
        "--oracle",
        default=None,
        metavar="M:F",
        help="scene oracle for --restorer oracle: fn(K, w2c, height, width) -> (rgb, depth)",
    )
    p.add_argument(
        "--degrade",
        type=float,
        default=None,
        metavar="L",
        help="simulated restoration artefacts after the restorer, in [0, 1]: 0 = none (default) .. 1 = strong",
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
        help="total training steps (the schedule stretches to fit; default: the preset's, cpu 1500, paper 30000)",
    )
    p.add_argument(
        "--downscale",
        type=float,
        default=None,
        metavar="F",
        help="divide the image size by F, in [1, 32] (default: the preset's, cpu 2, paper 1)",
    )
    p.add_argument("--device", choices=("cpu", "cuda"), default=None, help="default: cpu")
    p.add_argument("--seed", type=int, default=None, help="the seed, in [0, 2**32 - 1] (default 0)")
    p.add_argument(
        "--v2g-target-depth",
        choices=("render", "cached"),
        default=None,
        help="V2G's occlusion-mask depth: a fresh no-grad render, or the frame's latest render (no extra "
        "render); = --loop.v2g-target-depth; default: the config's",
    )
    p.add_argument(
        "--dis-preset",
        type=str.lower,
        default=None,
        metavar="P",
        help="V2G's flow teacher, v2g.DISTeacher(preset=P): ultrafast, fast or medium (default: medium)",
    )
    p.add_argument(
        "--dis-min-width",
        type=_min_width,
        default=None,
        metavar="N",
        help="the teacher's min_finest_width: DIS refines to a pyramid level at least N px wide and shrinks its "
        "patches below that width; an int >= 1 or none (OpenCV's presets). Default 256; 512 gives clips of "
        "256-511 px (a restorer at 2x of a 128 px trainer) 4 px patches: more accurate on orbit and room-like "
        "scenes, not better on a forward-facing one (docs/core.md)",
    )
    p.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default=None,
        help="the starting point of every setting: "
        + "; ".join(f"{n}: {pr.summary}" for n, pr in PRESETS.items())
        + " (default: cpu, or the saved run's with --resume)",
    )
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="reuse the settings of a run's config.json (its pipeline, run and v2g sections; any of them); "
        "options given here override it",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint, with its saved settings",
    )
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
    add_config_options(p)


def _min_width(text: str) -> int | str:
    """``--dis-min-width``: an int >= 1, or :data:`.resolve.NO_WIDTH` for none (None would read as not given)."""
    try:
        width = parse_min_width(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return NO_WIDTH if width is None else width


def add_train_parser(sub: Any) -> None:
    p = sub.add_parser(
        "train",
        help="train one sparse-view run (co-refinement loop)",
        usage="bi-flowgs train --data DIR --out RUN [--views K] [--preset {cpu,paper}] [--config FILE] "
        "[--resume] [--SECTION.FIELD VALUE ...] [options]",
        epilog=TRAIN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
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
