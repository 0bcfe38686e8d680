"""Gaussian model: activations, kNN scale initialisation, sparse-view point selection."""

from __future__ import annotations

import math

import pytest
import torch
from v2g.reference_pipelines.config import InitConfig
from v2g.reference_pipelines.gs.gaussians import (
    GaussianModel,
    initial_points,
    knn_scales,
    rgb_to_sh0,
    sh0_to_rgb,
)

from v2g.errors import ConfigError, ShapeError


def _brute_knn(points: torch.Tensor, k: int) -> torch.Tensor:
    out = []
    for i in range(len(points)):
        d = sorted(float((points[i] - points[j]).norm()) for j in range(len(points)) if j != i)[:k]
        out.append(math.sqrt(sum(x * x for x in d) / len(d)))
    return torch.tensor(out)


def test_knn_scales_match_brute_force() -> None:
    pts = torch.randn(40, 3, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(knn_scales(pts, 3), _brute_knn(pts, 3))
    torch.testing.assert_close(knn_scales(pts[:3], 5), _brute_knn(pts[:3], 2))


def test_from_points_activations_and_clamp() -> None:
    g = torch.Generator().manual_seed(0)
    pts = torch.randn(50, 3, generator=g)
    pts[1] = pts[0]  # a duplicate: its kNN distance is clamped from below, never log(0)
    pts[2] = torch.tensor([100.0, 0.0, 0.0])  # an outlier: clamped from above
    rgb = torch.rand(50, 3, generator=g)
    cfg = InitConfig(opacity=0.1, scale_min=1e-3, scale_max=0.05)
    model = GaussianModel.from_points(pts, rgb, scene_extent=2.0, cfg=cfg, sh_degree=2)
    assert len(model) == 50 and model.colors.shape == (50, 9, 3)
    torch.testing.assert_close(model.opacities, torch.full((50,), 0.1))
    torch.testing.assert_close(sh0_to_rgb(model.params["sh0"][:, 0]), rgb)
    scales = model.scales.detach()
    assert float(scales.min()) >= 2e-3 - 1e-9 and float(scales.max()) <= 0.1 + 1e-7
    assert float(scales[2, 0]) == pytest.approx(0.1)
    torch.testing.assert_close(model.quats, torch.tensor([1.0, 0, 0, 0]).expand(50, 4))
    assert float(model.params["shN"].detach().abs().sum()) == 0.0
    torch.testing.assert_close(rgb_to_sh0(torch.tensor([0.5])), torch.tensor([0.0]))


def test_shape_errors() -> None:
    with pytest.raises(ShapeError, match=r"expected points of shape \(N, 3\)"):
        GaussianModel.from_points(torch.zeros(4, 2), torch.zeros(4, 2), scene_extent=1.0)
    with pytest.raises(ShapeError, match=r"expected rgb of shape \(4, 3\)"):
        GaussianModel.from_points(torch.zeros(4, 3), torch.zeros(3, 3), scene_extent=1.0)
    with pytest.raises(ConfigError, match="positive finite scene_extent"):
        GaussianModel.from_points(torch.zeros(4, 3), torch.zeros(4, 3), scene_extent=-1.0)
    model = GaussianModel.from_points(torch.randn(4, 3), torch.rand(4, 3), scene_extent=1.0)
    params = {k: v.detach() for k, v in model.params.items()}
    params["shN"] = params["shN"][:, :3]
    with pytest.raises(ShapeError, match=r"expected shN of shape \(4, 15, 3\)"):
        GaussianModel(params, sh_degree=3)
    with pytest.raises(ShapeError, match="missing parameter"):
        GaussianModel({"means": torch.zeros(1, 3)})


def test_initial_points_methods_and_fallback() -> None:
    g = torch.Generator().manual_seed(0)
    pts, rgb = torch.randn(300, 3, generator=g), torch.rand(300, 3, generator=g)
    seen = torch.arange(300) % 3 == 0
    common = {
        "points": pts,
        "rgb": rgb,
        "seen_by_training_views": seen,
        "center": torch.zeros(3),
        "scene_extent": 1.0,
    }
    p, _, used = initial_points(
        InitConfig(min_points=10), generator=torch.Generator().manual_seed(0), **common
    )
    assert used == "sfm-train" and len(p) == 100
    torch.testing.assert_close(p, pts[::3])
    p, _, used = initial_points(InitConfig(method="sfm-all", max_points=50), generator=g, **common)
    assert used == "sfm-all" and len(p) == 50
    with pytest.warns(UserWarning, match="only 100 SfM points .* falling back to 64 random points"):
        p, _, used = initial_points(InitConfig(min_points=101, random_points=64), generator=g, **common)
    assert used == "random" and p.shape == (64, 3) and float(p.abs().max()) <= 3.0
    with pytest.raises(ConfigError, match="'sfm-train' needs a \\(P,\\) mask"):
        initial_points(InitConfig(), generator=g, **{**common, "seen_by_training_views": None})
