"""The data layer's command-line options: declared here, added to a command's parser by the CLI in one call.

``add_data_arguments(parser)`` adds ``--depth-scale S`` (scene units per stored ``depth_gt`` unit; required
for integer maps such as uint16 millimetres, see :mod:`.depth`). ``read_options(args)`` turns the parsed
namespace into the keyword arguments of :func:`.colmap.read_colmap`, so a new data option needs no change in
the commands.
"""

from __future__ import annotations

import argparse
from typing import Any

from .depth import DEPTH_SCALE_FLAG, check_depth_scale

__all__ = ["add_data_arguments", "read_options"]


def add_data_arguments(parser: argparse.ArgumentParser | Any) -> None:
    """Add the data options to ``parser`` (an ``ArgumentParser`` or an argument group)."""
    parser.add_argument(
        DEPTH_SCALE_FLAG,
        type=float,
        default=None,
        metavar="S",
        help="scene units per stored depth_gt unit (e.g. 0.001 for uint16 millimetres in a metre scene); "
        "needed for integer depth_gt maps, applied to float maps too (default: float maps in the model's units)",
    )


def read_options(args: argparse.Namespace) -> dict[str, Any]:
    """The :func:`.colmap.read_colmap` keyword arguments that the data options of ``args`` ask for.

    Raises:
        ConfigError: ``--depth-scale`` is not a finite number > 0.
    """
    return {"depth_scale": check_depth_scale(getattr(args, "depth_scale", None))}
