"""Known answers of the CPU renderer: one isotropic Gaussian, the transmittance stop, culling, and invariances."""

from __future__ import annotations

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from v2g.reference_pipelines.render import make_renderer
from v2g.reference_pipelines.render.cpu import CpuRenderer
from v2g.reference_pipelines.render.projection import MAX_EXTEND

from .render_helpers import make_cameras, make_scene, reference_render

F64 = torch.float64
W, H = 32, 24
K1 = torch.tensor(
    [[[50.0, 0, 16.5], [0, 50.0, 12.5], [0, 0, 1]]], dtype=F64
)  # optical axis at pixel (12, 16) centre
EYE = torch.eye(4, dtype=F64)[None]


def _gaussians(means, scale, opac, rgb=None):
    n = len(means)
    means = torch.tensor(means, dtype=F64)
    quats = torch.tensor([[1.0, 0, 0, 0]] * n, dtype=F64)
    scales = torch.tensor([[s, s, s] for s in scale], dtype=F64)
    opac = torch.tensor(opac, dtype=F64)
    rgb = torch.tensor(rgb if rgb is not None else [[1.0, 0.5, 0.25]] * n, dtype=F64)
    return means, quats, scales, opac, rgb


def test_single_isotropic_gaussian_peak_footprint_depth_radius() -> None:
    g = _gaussians([[0.0, 0.0, 2.0]], [0.04], [0.8])
    bg = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64)
    out = make_renderer("cpu")(*g, EYE, K1, W, H, backgrounds=bg)
    var = (50.0 * 0.04 / 2.0) ** 2 + 0.3  # (f s / z)^2 + eps2d, px^2
    jj, ii = torch.meshgrid(torch.arange(W, dtype=F64), torch.arange(H, dtype=F64), indexing="xy")
    r2 = (jj + 0.5 - 16.5) ** 2 + (ii + 0.5 - 12.5) ** 2
    want = 0.8 * torch.exp(-0.5 * r2 / var)
    want = torch.where(want >= 1.0 / 255.0, want, torch.zeros_like(want))
    assert out.alpha[0, 0, 12, 16].item() == 0.8  # the peak: alpha = opacity at the centre pixel
    torch.testing.assert_close(out.alpha[0, 0], want, atol=1e-12, rtol=0)
    assert 0 < (want > 0).sum() < W * H  # the 1/255 cut-off shapes the footprint
    torch.testing.assert_close(out.depth[0, 0], torch.where(want > 0, 2.0, 0.0).to(F64), atol=1e-12, rtol=0)
    rgb_want = (
        want[None] * torch.tensor([1.0, 0.5, 0.25], dtype=F64)[:, None, None]
        + (1 - want)[None] * bg[0, :, None, None]
    )
    torch.testing.assert_close(out.rgb[0], rgb_want, atol=1e-12, rtol=0)
    torch.testing.assert_close(out.means2d[0, 0], torch.tensor([16.5, 12.5], dtype=F64))
    extend = min(MAX_EXTEND, math.sqrt(2 * math.log(0.8 * 255)))
    assert out.radii.dtype == torch.int32 and out.radii[0, 0].item() == math.ceil(extend * math.sqrt(var))


def test_transmittance_stop_is_exclusive() -> None:
    # Two Gaussians of opacity 0.995 on the axis: after the first T = 0.005; the second would give 2.5e-5 <= 1e-4
    # and is not composited, so the centre pixel keeps alpha 0.995, the first colour and the first depth.
    red, green = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    g = _gaussians([[0.0, 0.0, 2.0], [0.0, 0.0, 3.0]], [0.3, 0.45], [0.995, 0.995], [red, green])
    out = make_renderer("cpu")(*g, EYE, K1, W, H)
    assert abs(out.alpha[0, 0, 12, 16].item() - 0.995) < 1e-12
    torch.testing.assert_close(out.rgb[0, :, 12, 16], torch.tensor([0.995, 0.0, 0.0], dtype=F64))
    assert abs(out.depth[0, 0, 12, 16].item() - 2.0) < 1e-12
    # With a weaker front Gaussian (0.5), T = 0.5 -> 0.0025 > 1e-4: both composite.
    g = _gaussians([[0.0, 0.0, 2.0], [0.0, 0.0, 3.0]], [0.3, 0.45], [0.5, 0.995], [red, green])
    out = make_renderer("cpu")(*g, EYE, K1, W, H)
    torch.testing.assert_close(out.rgb[0, :, 12, 16], torch.tensor([0.5, 0.5 * 0.995, 0.0], dtype=F64))
    assert abs(out.depth[0, 0, 12, 16].item() - (0.5 * 2 + 0.4975 * 3) / 0.9975) < 1e-12


def test_alpha_is_clamped_at_0_999_with_zero_opacity_gradient() -> None:
    g = list(_gaussians([[0.0, 0.0, 2.0]], [0.3], [1.0]))
    g[3].requires_grad_(True)
    out = make_renderer("cpu")(*g, EYE, K1, W, H)
    assert abs(out.alpha[0, 0, 12, 16].item() - 0.999) < 1e-12
    (out.alpha[0, 0, 12, 16]).backward()
    assert g[3].grad.item() == 0.0


def test_culling_behind_near_far_and_outside() -> None:
    g = list(_gaussians([[0.0, 0.0, -2.0], [0.0, 0.0, 0.005], [0.0, 0.0, 6.0], [50.0, 0.0, 2.0], [0.0, 0.0, 2.0]],
                        [0.1] * 5, [0.9] * 5))  # fmt: skip
    g[0].requires_grad_(True)
    out = make_renderer("cpu")(*g, EYE, K1, W, H, far_plane=5.0)
    assert out.radii[0].tolist()[:4] == [0, 0, 0, 0] and out.radii[0, 4] > 0
    only_last = make_renderer("cpu")(*[t[4:] for t in g], EYE, K1, W, H, far_plane=5.0)
    torch.testing.assert_close(out.rgb, only_last.rgb, atol=0, rtol=0)
    out.rgb.sum().backward()
    assert torch.all(g[0].grad[:4] == 0) and g[0].grad[4].abs().sum() > 0


def test_empty_render_is_background_and_differentiable() -> None:
    g = list(_gaussians([[0.0, 0.0, -2.0]], [0.1], [0.9]))
    g[0].requires_grad_(True)
    bg = torch.tensor([[0.3, 0.2, 0.1]], dtype=F64)
    out = make_renderer("cpu")(*g, EYE, K1, W, H, backgrounds=bg)
    assert torch.all(out.alpha == 0) and torch.all(out.depth == 0)
    torch.testing.assert_close(out.rgb[0], bg[0, :, None, None].expand(3, H, W))
    out.rgb.sum().backward()
    assert torch.all(g[0].grad == 0)


def test_camera_inside_the_cloud_matches_reference() -> None:
    # Some Gaussians are behind the camera or close to it; values must match the dense reference.
    m, q, s, o, c = make_scene(40, seed=11, scale=0.1)
    w, h = 20, 14
    vm = torch.eye(4, dtype=F64)[None]
    ks = torch.tensor([[[12.0, 0, 10.0], [0, 12.0, 7.0], [0, 0, 1]]], dtype=F64)
    out = make_renderer("cpu")(m, q, s, o, c, vm, ks, w, h, near_plane=0.2)
    z = m[:, 2]
    assert (z < 0).any() and (out.radii[0][z < 0.2] == 0).all()
    rgb, depth, _alpha, _ = reference_render(m, q, s, o, c[None], vm, ks, w, h, near=0.2)
    torch.testing.assert_close(out.rgb, rgb, atol=1e-10, rtol=0)
    torch.testing.assert_close(out.depth, depth, atol=1e-9, rtol=0)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), tile=st.sampled_from([2, 5, 16]), chunk=st.sampled_from([16, 1 << 22]))
def test_permutation_tile_and_chunk_invariance(seed: int, tile: int, chunk: int) -> None:
    m, q, s, o, c = make_scene(12, seed=seed, scale=0.25)
    vm, ks = make_cameras(2, 17, 11)
    base = CpuRenderer()(m, q, s, o, c, vm, ks, 17, 11)
    perm = torch.randperm(12, generator=torch.Generator().manual_seed(seed))
    other = CpuRenderer(tile_size=tile, chunk_elems=chunk)(
        m[perm], q[perm], s[perm], o[perm], c[perm], vm, ks, 17, 11
    )
    torch.testing.assert_close(other.rgb, base.rgb, atol=1e-12, rtol=0)
    torch.testing.assert_close(other.depth, base.depth, atol=1e-11, rtol=0)
    torch.testing.assert_close(other.radii, base.radii[:, perm])
    assert torch.all((base.alpha >= 0) & (base.alpha <= 1))


def test_no_grad_render_equals_grad_render() -> None:
    m, q, s, o, c = make_scene(30, seed=2, scale=0.2, dtype=torch.float32)
    vm, ks = make_cameras(2, 21, 13, dtype=torch.float32)
    with_grad = CpuRenderer()(m.requires_grad_(True), q, s, o, c, vm, ks, 21, 13)
    with torch.no_grad():
        without = CpuRenderer()(m, q, s, o, c, vm, ks, 21, 13)
    assert without.rgb.grad_fn is None and with_grad.rgb.grad_fn is not None
    torch.testing.assert_close(without.rgb, with_grad.rgb.detach(), atol=0, rtol=0)
    torch.testing.assert_close(without.depth, with_grad.depth.detach(), atol=0, rtol=0)


def test_zero_gaussians() -> None:
    means = torch.zeros(0, 3, dtype=F64, requires_grad=True)
    out = make_renderer("cpu")(
        means, torch.zeros(0, 4, dtype=F64), torch.zeros(0, 3, dtype=F64), torch.zeros(0, dtype=F64),
        torch.zeros(0, 3, dtype=F64), EYE, K1, W, H,
    )  # fmt: skip
    assert out.rgb.shape == (1, 3, H, W) and out.means2d.shape == (1, 0, 2) and out.radii.shape == (1, 0)
    assert torch.all(out.alpha == 0)
    out.rgb.sum().backward()
    assert means.grad is not None and means.grad.shape == (0, 3)
