"""The CPU rasterizer against the dense all-pairs reference renderer (values and gradients), and float64 gradcheck."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.render.cpu import CpuRenderer
from v2g.reference_pipelines.render.sh import sh_to_color

from .render_helpers import make_cameras, make_scene, reference_render

W, H = 22, 15  # not multiples of the tile sizes, so border tiles are exercised


def _ours(scene, vm, ks, tile_size=4, bg=None, sh_degree=None):
    m, q, s, o, c = scene
    return CpuRenderer(tile_size=tile_size)(m, q, s, o, c, vm, ks, W, H, backgrounds=bg, sh_degree=sh_degree)


def _ref(scene, vm, ks, bg=None, sh_degree=None):
    m, q, s, o, c = scene
    if sh_degree is None:
        rgb = c[None].expand(vm.shape[0], -1, -1)
    else:
        campos = torch.linalg.inv(vm)[:, :3, 3]
        rgb = sh_to_color(sh_degree, m[None] - campos[:, None], c[None])
    return reference_render(m, q, s, o, rgb, vm, ks, W, H, bg=bg)


CASES = {
    "sparse": {"n": 25, "seed": 0, "scale": 0.15, "opaque": False},
    # Thin rotated needles: the tile lists must follow the ellipse, not its bounding box.
    "needles": {"n": 20, "seed": 6, "scale": 0.3, "opaque": False, "needle": True},
    "layered-opaque": {
        "n": 50,
        "seed": 1,
        "scale": 0.35,
        "opaque": True,
    },  # hits the T <= 1e-4 stop and the 0.999 clamp
    "small": {
        "n": 40,
        "seed": 2,
        "scale": 0.03,
        "opaque": False,
    },  # footprints of about a pixel: the eps2d low-pass
}


def _scene(case):
    m, q, s, o, c = make_scene(case["n"], seed=case["seed"], scale=case["scale"])
    if case["opaque"]:
        o = 0.97 + 0.0299 * torch.rand(
            case["n"], dtype=torch.float64, generator=torch.Generator().manual_seed(5)
        )
    if case.get("needle"):
        s = s * torch.tensor([1.0, 0.03, 0.05], dtype=torch.float64)
    return m, q, s, o, c


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("tile_size", [3, 4, 8])
def test_matches_reference_values_and_gradients(name: str, tile_size: int) -> None:
    case = CASES[name]
    scene = [t.clone().requires_grad_(True) for t in _scene(case)]
    vm, ks = make_cameras(2, W, H)
    bg = torch.tensor([[0.2, 0.5, 0.9], [1.0, 0.0, 0.3]], dtype=torch.float64)
    out = _ours(scene, vm, ks, tile_size, bg=bg)
    rgb, depth, alpha, means2d = _ref(scene, vm, ks, bg=bg)
    assert alpha.max() > 0.5, "scene must cover pixels"
    if case["opaque"]:
        assert alpha.max() > 0.9998, "the opaque case must reach the transmittance stop"
    torch.testing.assert_close(out.rgb, rgb, atol=1e-10, rtol=0)
    torch.testing.assert_close(out.depth, depth, atol=1e-9, rtol=0)
    torch.testing.assert_close(out.alpha, alpha, atol=1e-10, rtol=0)
    torch.testing.assert_close(out.means2d, means2d, atol=1e-10, rtol=0)

    g = torch.Generator().manual_seed(3)
    wr, wd, wa = (torch.rand(x.shape, generator=g, dtype=torch.float64) for x in (rgb, depth, alpha))
    ours = torch.autograd.grad((out.rgb * wr).sum() + (out.depth * wd).sum() + (out.alpha * wa).sum(), scene)
    ref = torch.autograd.grad((rgb * wr).sum() + (depth * wd).sum() + (alpha * wa).sum(), scene)
    for name_, a, b in zip(["means", "quats", "scales", "opacities", "colors"], ours, ref):
        torch.testing.assert_close(a, b, atol=1e-8, rtol=1e-8, msg=lambda m, n=name_: f"grad {n}: {m}")


def test_sh_scene_matches_reference() -> None:
    scene = [t.requires_grad_(True) for t in make_scene(20, seed=4, sh_k=16, scale=0.2)]
    vm, ks = make_cameras(3, W, H)
    out = _ours(scene, vm, ks, sh_degree=3)
    rgb, depth, _alpha, _ = _ref(scene, vm, ks, sh_degree=3)
    torch.testing.assert_close(out.rgb, rgb, atol=1e-10, rtol=0)
    torch.testing.assert_close(out.depth, depth, atol=1e-9, rtol=0)
    ours = torch.autograd.grad(out.rgb.sum() + out.depth.mean(), scene)
    ref = torch.autograd.grad(rgb.sum() + depth.mean(), scene)
    for a, b in zip(ours, ref):
        torch.testing.assert_close(a, b, atol=1e-8, rtol=1e-8)


def test_means2d_gradient_for_densification() -> None:
    scene = [t.requires_grad_(True) for t in make_scene(25, seed=0)]
    vm, ks = make_cameras(2, W, H)
    out = _ours(scene, vm, ks)
    out.means2d.retain_grad()
    rgb, _, _, means2d = _ref(scene, vm, ks)
    means2d.retain_grad()
    out.rgb.sum().backward()
    rgb.sum().backward()
    assert out.means2d.grad is not None
    torch.testing.assert_close(out.means2d.grad, means2d.grad, atol=1e-9, rtol=0)
    assert torch.all(out.means2d.grad[out.radii == 0] == 0)
    assert out.means2d.grad[out.radii > 0].abs().sum() > 0


def test_float32_close_to_float64() -> None:
    scene64 = _scene(CASES["layered-opaque"])
    vm, ks = make_cameras(2, W, H)
    out64 = _ours(scene64, vm, ks)
    out32 = _ours([t.float() for t in scene64], vm.float(), ks.float())
    assert out32.rgb.dtype == torch.float32
    torch.testing.assert_close(out32.rgb.double(), out64.rgb, atol=2e-4, rtol=0)
    torch.testing.assert_close(out32.alpha.double(), out64.alpha, atol=2e-4, rtol=0)
    torch.testing.assert_close(out32.depth.double(), out64.depth, atol=2e-3, rtol=0)


def test_gradcheck_all_parameter_groups() -> None:
    w, h = 9, 7
    m, q, s, o, c = make_scene(5, seed=7, sh_k=4, scale=0.5)
    o = 0.3 + 0.4 * torch.rand(5, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    vm, ks = make_cameras(2, w, h)
    bg = torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], dtype=torch.float64)

    g = torch.Generator().manual_seed(2)
    wr, wd, wa = (torch.rand(2, k, h, w, generator=g, dtype=torch.float64) for k in (3, 1, 1))

    def fn(m, q, s, o, c):
        # A few random projections of the images keep the Jacobian small (one backward per output in gradcheck).
        out = CpuRenderer()(m, q, s, o, c, vm, ks, w, h, sh_degree=1, backgrounds=bg)
        return torch.stack(
            [(out.rgb * wr).sum((1, 2, 3)), (out.depth * wd).sum((1, 2, 3)), (out.alpha * wa).sum((1, 2, 3))]
        )

    inputs = tuple(t.clone().requires_grad_(True) for t in (m, q, s, o, c))
    out = CpuRenderer()(*inputs, vm, ks, w, h, sh_degree=1, backgrounds=bg)
    assert out.alpha.max() > 0.3 and (out.radii > 0).sum() >= 8
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)
