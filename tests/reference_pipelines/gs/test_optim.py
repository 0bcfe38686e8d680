"""The 3DGS optimiser set-up: groups, learning rates, position lr decay."""

from __future__ import annotations

import math

import pytest
import torch
from v2g.reference_pipelines.config import OptimConfig
from v2g.reference_pipelines.gs.gaussians import PARAM_NAMES, GaussianModel
from v2g.reference_pipelines.gs.optim import make_optimizer, means_lr, set_means_lr

from v2g.errors import ConfigError


def _model(n: int = 5) -> GaussianModel:
    g = torch.Generator().manual_seed(0)
    return GaussianModel.from_points(
        torch.randn(n, 3, generator=g), torch.rand(n, 3, generator=g), scene_extent=1.0
    )


def test_one_named_group_per_parameter_with_3dgs_rates() -> None:
    model = _model()
    opt = make_optimizer(model, OptimConfig(), scene_extent=2.5)
    assert [g["name"] for g in opt.param_groups] == list(PARAM_NAMES)
    lrs = {g["name"]: g["lr"] for g in opt.param_groups}
    assert lrs == pytest.approx(
        {
            "means": 1.6e-4 * 2.5,
            "scales": 5e-3,
            "quats": 1e-3,
            "opacities": 5e-2,
            "sh0": 2.5e-3,
            "shN": 2.5e-3 / 20,
        }
    )
    for g in opt.param_groups:
        assert len(g["params"]) == 1 and g["params"][0] is model.params[g["name"]]
        assert g["eps"] == 1e-15


def test_means_lr_decays_exponentially() -> None:
    cfg = OptimConfig()
    assert means_lr(0, cfg, 2.0, 1000) == pytest.approx(3.2e-4)
    assert means_lr(1000, cfg, 2.0, 1000) == pytest.approx(3.2e-6)
    assert means_lr(500, cfg, 2.0, 1000) == pytest.approx(math.sqrt(3.2e-4 * 3.2e-6))
    assert means_lr(250, cfg, 2.0, 1000) == pytest.approx(3.2e-4 * 0.01**0.25)
    assert means_lr(5000, cfg, 2.0, 1000) == pytest.approx(3.2e-6)


def test_set_means_lr_changes_only_the_means_group() -> None:
    opt = make_optimizer(_model(), OptimConfig(), 1.0)
    before = {g["name"]: g["lr"] for g in opt.param_groups}
    set_means_lr(opt, 1.234)
    after = {g["name"]: g["lr"] for g in opt.param_groups}
    assert after["means"] == 1.234
    assert {k: v for k, v in after.items() if k != "means"} == {
        k: v for k, v in before.items() if k != "means"
    }


def test_bad_extent_is_an_error() -> None:
    with pytest.raises(ConfigError, match="positive finite scene_extent, got 0.0"):
        make_optimizer(_model(), OptimConfig(), 0.0)
