"""``bi-flowgs``: the command line of the reference Bi-FlowGS pipeline, a leaf package nothing else imports.

Subcommands (one module each, with an ``add_<name>_parser`` that declares the options and a command that runs it):

- ``bi-flowgs demo`` (:mod:`.demo`): the embedded demo scene, baseline (``--no-v2g``) and +V2G, then a table of
  PSNR, SSIM and depth error on the test views against ground truth.
- ``bi-flowgs train --data DIR --views 3 --out RUN [...]`` (:mod:`.train`): one co-refinement run into a run folder
  (:mod:`..runs`); every config field is an option (:mod:`.config_options`), with ``--preset``, ``--config`` and
  ``--resume`` resolved by :mod:`.resolve`.
- ``bi-flowgs render --run RUN [--data DIR] --split test --out OUT`` (:mod:`.render`): per-view RGB / depth / alpha
  and a trajectory video from a finished (or checkpointed) run.
- ``bi-flowgs eval`` (:mod:`.eval`) and ``bi-flowgs bench`` (:mod:`.bench`).

Errors in the input (missing folders, bad splits, non-pinhole cameras, ``--device cuda`` without CUDA, ...) end the
command with exit status 2 and a one-line message naming the path or option.
"""

from __future__ import annotations

import argparse
import sys

from v2g.errors import V2GError

from .bench import add_bench_parser
from .demo import add_demo_parser, child_command
from .eval import add_eval_parser
from .render import add_render_parser
from .train import add_train_parser

__all__ = ["build_parser", "child_command", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The ``bi-flowgs`` argument parser (one subparser per subcommand)."""
    parser = argparse.ArgumentParser(
        prog="bi-flowgs",
        description="Reference Bi-FlowGS pipeline: sparse-view 3DGS + restorer + V2G co-refinement.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="{demo,train,render,eval,bench}")
    add_demo_parser(sub)
    add_train_parser(sub)
    add_render_parser(sub)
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
