"""Adaptive density control on hand-made statistics: which Gaussians clone, split, prune; Adam moments follow."""

from __future__ import annotations

import math

import pytest
import torch
from v2g.reference_pipelines.config import DensifyConfig, OptimConfig
from v2g.reference_pipelines.gs.densify import (
    DensifyState,
    accumulate,
    density_control,
    quat_to_rotmat,
    reset_opacity,
    size_allowance,
)
from v2g.reference_pipelines.gs.gaussians import PARAM_NAMES, GaussianModel
from v2g.reference_pipelines.gs.optim import make_optimizer

from v2g.errors import ShapeError

HIGH, LOW = 1e-3, 1e-5  # mean NDC gradients above / below the 2e-4 threshold


def _logit(p: float) -> float:
    return math.log(p / (1 - p))


def _scene() -> tuple[GaussianModel, torch.optim.Adam, DensifyState]:
    """Six Gaussians, each one case of the rules (scene extent 1)."""
    #        0: clone     1: split   2: keep    3: prune   4: split+prune  5: too big
    scale = [0.005, 0.05, 0.005, 0.005, 0.05, 0.5]
    opac = [0.5, 0.5, 0.5, 0.001, 0.001, 0.5]
    grads = [HIGH, HIGH, LOW, LOW, HIGH, LOW]
    n = len(scale)
    g = torch.Generator().manual_seed(3)
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    params = {
        "means": torch.arange(n, dtype=torch.float32)[:, None].repeat(1, 3),
        "scales": torch.log(torch.tensor(scale))[:, None].repeat(1, 3) + torch.tensor([0.0, -0.1, -0.2]),
        "quats": quats,
        "opacities": torch.tensor([_logit(p) for p in opac]),
        "sh0": torch.randn(n, 1, 3, generator=g),
        "shN": torch.randn(n, 15, 3, generator=g),
    }
    model = GaussianModel(params, sh_degree=3)
    opt = make_optimizer(model, OptimConfig(), 1.0)
    # one Adam step with row-identifiable gradients, so that the moments of each row are known
    for name in PARAM_NAMES:
        p = model.params[name]
        p.grad = (
            (torch.arange(n, dtype=torch.float32) + 1).reshape(n, *([1] * (p.ndim - 1))).expand_as(p).clone()
        )
    opt.step()
    state = DensifyState(torch.tensor(grads) * 4, torch.full((n,), 4.0))
    return model, opt, state


def _moments(model: GaussianModel, opt: torch.optim.Adam, name: str) -> torch.Tensor:
    return opt.state[model.params[name]]["exp_avg"]


def test_clone_split_prune_and_moments() -> None:
    model, opt, state = _scene()
    before = {k: v.detach().clone() for k, v in model.params.items()}
    cfg = DensifyConfig(start=0, every=1, stop=100, reset_every=0)
    out = density_control(model, opt, state, 10, cfg, 1.0, generator=torch.Generator().manual_seed(5))
    assert out == {"cloned": 1, "split": 2, "pruned": 3, "reset": 0}
    # order: survivors [0, 2, 5], the clone 0', children of 1 and 4 as [1a, 4a, 1b, 4b] minus pruned 4a, 4b
    assert len(model) == 6
    for name in PARAM_NAMES:
        p = model.params[name].detach()
        if name not in ("means", "scales"):
            torch.testing.assert_close(p, before[name][[0, 2, 5, 0, 1, 1]])
        assert p.shape[0] == 6
        assert opt.param_groups[PARAM_NAMES.index(name)]["params"][0] is model.params[name]
        m = _moments(model, opt, name)
        assert m.shape == p.shape
        # survivors keep their own moments (0.1 * grad = 0.1 * (row + 1)); new Gaussians start at zero
        expected = torch.tensor([1.0, 3.0, 6.0, 0.0, 0.0, 0.0]) * 0.1
        torch.testing.assert_close(m.reshape(6, -1)[:, 0], expected)
        assert opt.state[model.params[name]]["exp_avg_sq"].shape == p.shape
    torch.testing.assert_close(model.params["means"][:4].detach(), before["means"][[0, 2, 5, 0]])
    torch.testing.assert_close(model.params["scales"][:4].detach(), before["scales"][[0, 2, 5, 0]])
    torch.testing.assert_close(model.params["scales"][4:].detach(), before["scales"][[1, 1]] - math.log(1.6))
    # children drawn from the parent's Gaussian: mu + R diag(s) z with the generator's z
    z = torch.randn(2, 2, 3, generator=torch.Generator().manual_seed(5))
    rot = quat_to_rotmat(before["quats"][[1, 4]])
    offsets = torch.einsum("sij,bsj->bsi", rot, z * before["scales"][[1, 4]].exp())
    torch.testing.assert_close(model.params["means"][4].detach(), before["means"][1] + offsets[0, 0])
    torch.testing.assert_close(model.params["means"][5].detach(), before["means"][1] + offsets[1, 0])
    assert state.grad2d.shape == (6,) and float(state.grad2d.abs().sum()) == 0.0
    assert state.count.shape == (6,) and float(state.count.sum()) == 0.0


def test_too_big_pruned_only_after_the_first_reset() -> None:
    model, opt, state = _scene()
    cfg = DensifyConfig(start=0, every=1, stop=100, reset_every=20)
    density_control(model, opt, state, 10, cfg, 1.0)
    assert (model.scales.max(dim=-1).values > 0.4).sum() == 1
    model, opt, state = _scene()
    out = density_control(model, opt, state, 21, cfg, 1.0)
    assert out["pruned"] == 4
    assert (model.scales.max(dim=-1).values > 0.4).sum() == 0


def test_size_rule_scales_with_the_distance_to_the_nearest_camera() -> None:
    """Gaussian 5 (scale 0.5 at (5, 5, 5)) is too big for E = 1 (limit 0.1), but 8.66 from a camera at the origin
    allows 0.866; next to a camera the limit is E's again, and 3DGS's rule ignores the cameras."""
    cfg = DensifyConfig(start=0, every=1, stop=100, reset_every=20)
    far = torch.zeros(1, 3)
    near = torch.tensor([[5.0, 5.0, 5.1]])
    model, opt, state = _scene()
    assert density_control(model, opt, state, 21, cfg, 1.0, camera_centres=far)["pruned"] == 3
    assert (model.scales.max(dim=-1).values > 0.4).sum() == 1
    model, opt, state = _scene()
    assert (
        density_control(model, opt, state, 21, cfg, 1.0, camera_centres=torch.cat([far, near]))["pruned"] == 4
    )
    model, opt, state = _scene()
    off = DensifyConfig(start=0, every=1, stop=100, reset_every=20, prune_scale_by_distance=False)
    assert density_control(model, opt, state, 21, off, 1.0, camera_centres=far)["pruned"] == 4
    got = size_allowance(torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 0.5]]), 1.0, torch.zeros(2, 3))
    assert got.tolist() == [3.0, 1.0]


def test_growth_budget_keeps_the_highest_gradients() -> None:
    model, opt, state = _scene()
    state.grad2d[1] *= 2  # Gaussian 1 has the largest gradient
    cfg = DensifyConfig(start=0, every=1, stop=100, reset_every=0, max_gaussians=7)
    out = density_control(model, opt, state, 10, cfg, 1.0)
    assert (out["cloned"], out["split"]) == (0, 1)


@pytest.mark.parametrize("step", [5, 7, 100, 150])
def test_no_refinement_outside_the_window(step: int) -> None:
    model, opt, state = _scene()
    cfg = DensifyConfig(start=5, every=2, stop=100, reset_every=0)
    out = density_control(model, opt, state, step, cfg, 1.0)
    assert out == {"cloned": 0, "split": 0, "pruned": 0, "reset": 0}
    assert len(model) == 6


def test_opacity_reset_clamps_and_zeroes_moments() -> None:
    model, opt, state = _scene()
    cfg = DensifyConfig(start=1000, stop=100_000, reset_every=30, prune_opacity=0.005)
    assert density_control(model, opt, state, 0, cfg, 1.0)["reset"] == 0
    low = model.opacities[[3, 4]].detach().clone()  # below 0.01 (moved a little by the Adam step)
    assert bool((low < 0.01).all())
    out = density_control(model, opt, state, 60, cfg, 1.0)
    assert out["reset"] == 1
    torch.testing.assert_close(model.opacities[[0, 1, 2, 5]], torch.full((4,), 0.01))
    torch.testing.assert_close(model.opacities[[3, 4]], low)
    assert float(_moments(model, opt, "opacities").abs().sum()) == 0.0
    assert float(_moments(model, opt, "means").abs().sum()) > 0.0
    reset_opacity(model, opt, 0.5)  # never raises an opacity
    torch.testing.assert_close(model.opacities[[3, 4]], low)


def test_accumulate_converts_to_ndc_and_counts_visible() -> None:
    state = DensifyState.zeros(3)
    grad = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [3.0, 4.0]], [[1.0, 1.0], [2.0, 0.0], [9.0, 9.0]]])
    radii = torch.tensor([[1, 2, 0], [3, 0, 0]], dtype=torch.int32)
    accumulate(state, grad, radii, width=8, height=4)  # x * 4, y * 2
    torch.testing.assert_close(state.grad2d, torch.tensor([4.0 + math.hypot(4, 2), 2.0, 0.0]))
    torch.testing.assert_close(state.count, torch.tensor([2.0, 1.0, 0.0]))
    with pytest.raises(ShapeError, match=r"expected means2d_grad \(C, 3, 2\) and radii \(C, 3\)"):
        accumulate(state, grad[:, :2], radii[:, :2], 8, 4)


def test_quat_to_rotmat_is_a_rotation() -> None:
    q = torch.randn(10, 4, generator=torch.Generator().manual_seed(0))
    r = quat_to_rotmat(q)
    torch.testing.assert_close(r @ r.transpose(1, 2), torch.eye(3).expand(10, 3, 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(10))
    # 90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45) maps x to y
    rz = quat_to_rotmat(torch.tensor([[math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]]))[0]
    torch.testing.assert_close(rz @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]))
