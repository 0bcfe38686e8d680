"""graphdeco's model-folder layout: cameras.json entries (known answers) and the iteration folder's PLY."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from v2g.reference_pipelines.gs.gaussians import GaussianModel
from v2g.reference_pipelines.gs.ply import read_ply
from v2g.reference_pipelines.gs.viewer import cameras_json, write_graphdeco_layout


def _camera() -> tuple[torch.Tensor, torch.Tensor]:
    """A camera at (1, 2, 3) turned 90 degrees about y: w2c = [R | -R c]."""
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    R = torch.tensor([[c, 0, -s], [0, 1, 0], [s, 0, c]], dtype=torch.float64)
    centre = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    w2c = torch.eye(4, dtype=torch.float64)
    w2c[:3, :3], w2c[:3, 3] = R, -R @ centre
    K = torch.tensor([[30.0, 0, 16], [0, 28.0, 12], [0, 0, 1]], dtype=torch.float64)
    return K[None], w2c[None]


def test_cameras_json_is_graphdecos_layout() -> None:
    K, w2c = _camera()
    (entry,) = cameras_json(["img_07.png"], K, w2c, 32, 24)
    assert list(entry) == ["id", "img_name", "width", "height", "position", "rotation", "fy", "fx"]
    assert (
        entry["id"] == 0 and entry["img_name"] == "img_07" and (entry["width"], entry["height"]) == (32, 24)
    )
    assert torch.allclose(
        torch.tensor(entry["position"], dtype=torch.float64),
        torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64),
    )
    # rotation: camera-to-world, i.e. R^T (its columns are the camera axes in the world)
    assert torch.allclose(torch.tensor(entry["rotation"], dtype=torch.float64), w2c[0, :3, :3].T, atol=1e-12)
    assert (entry["fx"], entry["fy"]) == (30.0, 28.0)


def test_write_graphdeco_layout(tmp_path: Path) -> None:
    n = 5
    model = GaussianModel(
        {
            "means": torch.randn(n, 3),
            "sh0": torch.rand(n, 1, 3),
            "shN": torch.zeros(n, 15, 3),
            "opacities": torch.zeros(n),
            "scales": torch.full((n, 3), -2.0),
            "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        },
        sh_degree=3,
    )
    K, w2c = _camera()
    ply = write_graphdeco_layout(tmp_path, model, 1500, ["a.png"], K, w2c, 32, 24, source_path="/data/scene")
    assert ply == tmp_path / "point_cloud" / "iteration_1500" / "point_cloud.ply"
    assert torch.equal(read_ply(ply).params["means"], model.params["means"])
    assert json.loads((tmp_path / "cameras.json").read_text())[0]["img_name"] == "a"
    args = (tmp_path / "cfg_args").read_text()
    assert args.startswith("Namespace(sh_degree=3, source_path='/data/scene'")
