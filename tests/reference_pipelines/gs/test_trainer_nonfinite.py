"""The trainer keeps one degenerate Gaussian from poisoning the model: non-finite gradients are zeroed per
Gaussian, Gaussians with a non-finite parameter are removed, and both are counted."""

from __future__ import annotations

import math

import torch
from v2g.reference_pipelines.config import PipelineConfig
from v2g.reference_pipelines.gs.gaussians import GaussianModel
from v2g.reference_pipelines.gs.trainer import SceneTrainer
from v2g.reference_pipelines.render import make_renderer


def _trainer(n: int = 12) -> SceneTrainer:
    g = torch.Generator().manual_seed(0)
    params = {
        "means": torch.randn(n, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 3.0]),
        "scales": torch.full((n, 3), math.log(0.1)),
        "quats": torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
        "opacities": torch.zeros(n),
        "sh0": torch.rand(n, 1, 3, generator=g),
        "shN": torch.zeros(n, 15, 3),
    }
    cfg = PipelineConfig()
    cfg.densify.start = 10_000  # no density control in these few steps
    return SceneTrainer(GaussianModel(params), cfg, make_renderer("cpu"), 1.0, torch.device("cpu"))


def _view() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    K = torch.tensor([[[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]])
    return K, torch.eye(4)[None], torch.full((1, 3, 24, 32), 0.5)


def test_a_nonfinite_gradient_is_zeroed_for_its_gaussian_only() -> None:
    tr = _trainer()
    before = {k: v.detach().clone() for k, v in tr.model.params.items()}

    def poison(out, base):  # a NaN term that reaches Gaussian 2 only
        return tr.model.params["means"][2].sum() * float("nan"), {}

    K, w2c, target = _view()
    res = tr.train_step(K, w2c, target, [1.0], extra=poison)
    assert res.densify["nonfinite_grad"] == 1 and res.densify["nonfinite_removed"] == 0
    assert all(bool(torch.isfinite(p).all()) for p in tr.model.params.values())
    assert len(tr.model) == 12
    assert torch.equal(tr.model.params["means"][2], before["means"][2])  # zero gradient, zero Adam moments
    assert not torch.equal(tr.model.params["means"], before["means"])  # the others were updated
    for state in tr.optimizer.state.values():
        assert all(bool(torch.isfinite(v).all()) for v in state.values() if isinstance(v, torch.Tensor))


def test_a_gaussian_with_a_nonfinite_parameter_is_removed() -> None:
    tr = _trainer()
    with torch.no_grad():
        tr.model.params["quats"][5] = float("nan")
        tr.model.params["means"][7, 0] = float("inf")
    K, w2c, target = _view()
    res = tr.train_step(K, w2c, target, [1.0])
    assert res.densify["nonfinite_removed"] == 2 and len(tr.model) == 10
    assert all(bool(torch.isfinite(p).all()) for p in tr.model.params.values())
    assert len(tr.densify_state.grad2d) == len(tr.model)
    res = tr.train_step(K, w2c, target, [1.0])  # and training goes on
    assert math.isfinite(res.loss) and res.densify["nonfinite_removed"] == 0
