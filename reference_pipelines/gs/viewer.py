"""The graphdeco model-folder layout, so that SIBR's ``gaussianViewer`` and SuperSplat open a run directly::

    RUN/point_cloud/iteration_N/point_cloud.ply   the standard 3DGS PLY (:mod:`.ply`), the dataset's frame
    RUN/cameras.json                              every camera, graphdeco's ``camera_to_JSON`` layout
    RUN/cfg_args                                  the argument record SIBR reads (SH degree, source path)

``cameras.json`` entries (graphdeco ``utils/camera_utils.py``): ``id``, ``img_name`` (the image name without its
extension), ``width``, ``height`` (pixels at the training resolution), ``position`` (the camera centre, world
frame), ``rotation`` (3 x 3, the camera-to-world rotation, rows; OpenCV axes: x right, y down, z forward), ``fy``,
``fx`` (focal lengths in pixels).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor

from ..files import atomic_write_text
from .gaussians import GaussianModel
from .ply import write_ply

__all__ = ["cameras_json", "write_graphdeco_layout"]


def cameras_json(
    names: Sequence[str], K: Tensor, w2c: Tensor, width: int, height: int
) -> list[dict[str, object]]:
    """graphdeco's ``cameras.json`` entries for cameras (N, 3, 3) intrinsics and (N, 4, 4) world-to-camera."""
    c2w = torch.linalg.inv(w2c.double())
    return [
        {
            "id": i,
            "img_name": Path(n).stem,
            "width": int(width),
            "height": int(height),
            "position": c2w[i, :3, 3].tolist(),
            "rotation": c2w[i, :3, :3].tolist(),
            "fy": float(K[i, 1, 1]),
            "fx": float(K[i, 0, 0]),
        }
        for i, n in enumerate(names)
    ]


def write_graphdeco_layout(
    run_dir: str | Path,
    model: GaussianModel,
    iteration: int,
    names: Sequence[str],
    K: Tensor,
    w2c: Tensor,
    width: int,
    height: int,
    source_path: str | Path = "",
) -> Path:
    """Write the layout of the module docstring into ``run_dir``; ``model`` and ``w2c`` in the same (dataset) frame.

    Returns:
        The path of the iteration's ``point_cloud.ply``.
    """
    run_dir = Path(run_dir)
    ply = run_dir / "point_cloud" / f"iteration_{int(iteration)}" / "point_cloud.ply"
    write_ply(ply, model)
    atomic_write_text(run_dir / "cameras.json", json.dumps(cameras_json(names, K, w2c, width, height)))
    atomic_write_text(
        run_dir / "cfg_args",
        (
            f"Namespace(sh_degree={model.sh_degree}, source_path={str(source_path)!r}, model_path={str(run_dir)!r}, "
            "images='images', resolution=-1, white_background=False, data_device='cuda', eval=True)"
        ),
    )
    return ply
