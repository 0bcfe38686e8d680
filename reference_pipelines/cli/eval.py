"""``bi-flowgs eval --run RUN [--data DIR]``: evaluate a run folder on its test views (:mod:`..evaluate.run`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = ["add_eval_parser", "add_lpips_options"]


def add_lpips_options(p: argparse.ArgumentParser) -> None:
    """``--lpips-backbone``, ``--lpips-linear``, ``--lpips-net`` (local weight files; never downloaded)."""
    p.add_argument("--lpips-backbone", default=None, metavar="PATH", help="local AlexNet/VGG16 state dict")
    p.add_argument("--lpips-linear", default=None, metavar="PATH", help="local LPIPS linear heads (alex.pth)")
    p.add_argument("--lpips-net", choices=("alex", "vgg"), default="alex")


def add_eval_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``bi-flowgs eval --run RUN [--data DIR]`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "eval", help="evaluate a run on its test views: metrics.json, a Markdown table, maps"
    )
    p.add_argument("--run", required=True, help="a run folder written by `bi-flowgs train` or the bench")
    p.add_argument(
        "--data", default=None, help="the run's scene folder (default: the one its config.json records)"
    )
    p.add_argument("--out", default=None, help="output folder (default: RUN/eval)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    add_lpips_options(p)
    p.add_argument(
        "--tau", type=float, default=None, help="F-score threshold in dataset units (default: none)"
    )
    p.add_argument(
        "--gt-points", default=None, metavar="FILE", help="F-score reference points (.npy or .ply)"
    )
    p.set_defaults(func=_cmd_eval)
    return p


def _cmd_eval(args: argparse.Namespace) -> int:
    from ..evaluate.run import evaluate_run

    m = evaluate_run(
        args.run,
        args.data,
        out=args.out,
        device=args.device,
        lpips_backbone=args.lpips_backbone,
        lpips_linear=args.lpips_linear,
        lpips_net=args.lpips_net,
        tau=args.tau,
        gt_points=args.gt_points,
    )
    keys = ("psnr", "ssim", "lpips", "abs_rel", "delta1", "reproj_mean", "num_points")
    print(json.dumps({k: m.get(k) for k in keys}, indent=1))
    print(f"wrote {Path(args.out) if args.out else Path(args.run) / 'eval'}/metrics.json and metrics.md")
    return 0
