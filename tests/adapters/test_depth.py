"""Depth providers: each recovers the true z-depth of a two-plane scene from its host's output convention."""

from __future__ import annotations

import pytest
import torch
from v2g.adapters import depth as dp
from v2g.adapters.genfusion import GenFusionAdapter
from v2g.adapters.graphdeco import GraphdecoAdapter
from v2g.adapters.gsfixer import GSFixerAdapter
from v2g.adapters.gsplat import render_depth_from_rasterize
from v2g.adapters.viewcrafter import ViewCrafterAdapter

import v2g
from v2g.errors import ConfigError, ShapeError

from .hosts import scene as sc

H, W = 36, 48


@pytest.fixture(scope="module")
def setup() -> tuple[sc.GaussianModel, v2g.Cameras, torch.Tensor]:
    model = sc.GaussianModel(sc.two_planes())
    cams = sc.look_cameras([0.0], H, W, yaw_per_x=0.0, cx_shift=2.5)
    # the truth: 2 where only the near plane is seen, 3 where only the far one is (pixel columns from the K)
    u = torch.arange(W) + 0.5
    x_over_z = (u - cams.K[0, 0, 2].float()) / cams.K[0, 0, 0].float()
    truth = torch.full((1, 1, H, W), float("nan"))
    sigma_px = 0.05 * cams.K[0, 0, 0].float()
    boundary = cams.K[0, 0, 2].float()  # both planes meet at x = 0
    truth[..., u < boundary - 3.5 * sigma_px] = 2.0
    truth[..., u > boundary + 3.5 * sigma_px] = 3.0
    assert bool((x_over_z.abs() < 1).all())
    return model, cams, truth


def check_recovers(depth: torch.Tensor, alpha: torch.Tensor, truth: torch.Tensor) -> None:
    mask = torch.isfinite(truth) & (alpha > 0.5)
    assert int(mask.sum()) > 200
    torch.testing.assert_close(depth[mask], truth[mask], atol=1e-5, rtol=0)


def test_surfel_depth_2dgs(setup) -> None:
    model, cams, truth = setup
    depth, alpha = GenFusionAdapter().depth_source(sc.render_2dgs, model, None, torch.zeros(3))(cams, True)
    assert depth.shape == alpha.shape == (1, 1, H, W) and depth.requires_grad
    check_recovers(depth, alpha, truth)


def test_accumulated_depth_guidedvd(setup) -> None:
    model, cams, truth = setup
    depth, alpha = ViewCrafterAdapter().depth_source(sc.render_confidence, model, None, torch.zeros(3))(
        cams, True
    )
    check_recovers(depth, alpha, truth)
    raw = sc.render_confidence(v2g.adapters.conventions.graphdeco_view(cams), model, None, None)["depth"]
    assert (raw[None] - depth).abs().max() > 0.5  # the raw accumulated depth is not z where alpha < 1


def test_override_pass_dr_aa_exact_where_inverse_depth_is_biased(setup) -> None:
    model, cams, truth = setup
    bg = torch.ones(3)  # white background: the override pass must render on black
    depth, alpha = GSFixerAdapter().depth_source(sc.render_dr_aa, model, None, bg)(cams, True)
    check_recovers(depth, alpha, truth)
    # the host's own output: inverse depth without alpha; 1 / invdepth is z / alpha for one surface
    pkg = sc.render_dr_aa(v2g.adapters.conventions.graphdeco_view(cams), model, None, bg)
    naive = 1.0 / pkg["depth"][None].clamp_min(1e-8)
    rim = (alpha > 0.05) & (alpha < 0.7)
    assert int(rim.sum()) > 10
    _, ed, _ = sc.render_truth(sc.two_planes(), cams)
    assert float(((naive - ed).abs() / ed)[rim].mean().detach()) > 0.4
    torch.testing.assert_close(depth[rim], ed[rim], atol=1e-4, rtol=1e-5)


def test_graphdeco_adapter_capture_and_depth(setup) -> None:
    model, cams, truth = setup
    adapter = GraphdecoAdapter()
    depth, alpha = adapter.depth_source(sc.render_dr_aa, model, None, torch.ones(3))(cams, True)
    check_recovers(depth, alpha, truth)
    views = [v2g.adapters.conventions.graphdeco_view(cams)] * 2
    got = []

    class Rec:
        @v2g.hookimpl
        def v2g_clip_restored(self, frames, cameras, clip_id):
            got.append(cameras)

    adapter.plugin_manager.register(Rec())
    assert adapter.capture_views(torch.rand(2, 3, H // 2, W // 2), views) == ["r0/c0"]
    torch.testing.assert_close(got[0].K[0], cams.resize(H // 2, W // 2).K[0], atol=1e-4, rtol=0)


def test_override_pass_gradient_equals_expected_depth_gradient(setup) -> None:
    model, cams, _ = setup
    w = torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(3))
    d_override, a = GSFixerAdapter().depth_source(sc.render_dr_aa, model, None, torch.zeros(3))(cams, True)
    g_override = torch.autograd.grad((d_override * w * (a > 0.05)).sum(), model.get_xyz)[0]
    d_ed, a2 = GenFusionAdapter().depth_source(sc.render_2dgs, model, None, torch.zeros(3))(cams, True)
    g_ed = torch.autograd.grad((d_ed * w * (a2 > 0.05)).sum(), model.get_xyz)[0]
    assert g_ed.abs().max() > 1e-3
    torch.testing.assert_close(g_override, g_ed, atol=1e-4 * float(g_ed.abs().max()), rtol=1e-3)


def test_gsplat_rgb_ed(setup) -> None:
    model, cams, truth = setup

    def rasterize(camtoworlds, Ks, width, height, render_mode):
        viewmats = torch.linalg.inv(camtoworlds)
        out = sc.RENDERER(
            model.get_xyz,
            model._rotation,
            model._scaling,
            model.get_opacity,
            model._color,
            viewmats,
            Ks,
            width,
            height,
            near_plane=0.2,
        )
        colors = torch.cat([out.rgb, out.depth * (1.0 if render_mode.endswith("ED") else out.alpha)], 1)
        return colors.permute(0, 2, 3, 1), out.alpha.permute(0, 2, 3, 1), {}

    for mode in ("RGB+ED", "RGB+D"):
        depth, alpha = render_depth_from_rasterize(rasterize, render_mode=mode)(cams, True)
        check_recovers(depth, alpha, truth)
    with torch.no_grad():
        depth, _ = render_depth_from_rasterize(rasterize)(cams, False)
    assert not depth.requires_grad


def test_no_grad_for_target_view(setup) -> None:
    model, cams, _ = setup
    depth, _ = GenFusionAdapter().depth_source(sc.render_2dgs, model, None, torch.zeros(3))(cams, False)
    assert not depth.requires_grad


def test_errors() -> None:
    with pytest.raises(ConfigError, match="has no 'surf_depth'"):
        dp.surfel_depth({"rend_alpha": torch.ones(1, 2, 2)})
    with pytest.raises(
        ShapeError, match=r"expected surf_depth of shape \(1, H, W\), got \(2, 2, 1\). It looks"
    ):
        dp.surfel_depth({"surf_depth": torch.ones(2, 2, 1), "rend_alpha": torch.ones(1, 2, 2)})
    with pytest.raises(ShapeError, match="expected depth to be a tensor"):
        dp.accumulated_depth([1.0], torch.ones(1, 2, 2))
    with pytest.raises(ShapeError, match="differ"):
        dp.accumulated_depth(torch.ones(1, 2, 2), torch.ones(1, 3, 3))
    with pytest.raises(ConfigError, match="ray distances, not z-depth"):
        dp.gsplat_depth(torch.ones(1, 2, 2, 4), torch.ones(1, 2, 2, 1), render_mode="RGB+Ed")
    with pytest.raises(ShapeError, match=r"render_colors of shape \(C, H, W, 4\)"):
        dp.gsplat_depth(torch.ones(1, 4, 2, 2), torch.ones(1, 2, 2, 1))
    with pytest.raises(ShapeError, match="render_alphas of shape"):
        dp.gsplat_depth(torch.ones(1, 2, 2, 4), torch.ones(1, 1, 2, 2))
    with pytest.raises(ShapeError, match=r"means of shape \(N, 3\)"):
        dp.override_colours(torch.ones(4, 2), torch.eye(4))
    with pytest.raises(ShapeError, match=r"world_view_transform of shape \(4, 4\)"):
        dp.override_colours(torch.ones(4, 3), torch.eye(3))
    with pytest.raises(ShapeError, match=r"image of shape \(3, H, W\)"):
        dp.depth_from_override(torch.ones(1, 3, 2, 2), 1.0)
    with pytest.raises(ConfigError, match="expected a callable"):
        dp.HostRenderDepth(3)
    with pytest.raises(ConfigError, match="expected v2g.Cameras"):
        dp.HostRenderDepth(lambda c: c)(torch.eye(4), True)
    with pytest.raises(ConfigError, match="has no 'alpha'"):
        ViewCrafterAdapter(depth_key="depth")._render_one(
            lambda *a, **k: {"depth": torch.ones(1, 2, 2)}, None, None, None, sc.look_cameras([0.0], 2, 2)
        )


def test_override_colours_behind_camera() -> None:
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 4.0], [0.0, 0.0, -1.0]])
    colours, scale = dp.override_colours(means, torch.eye(4))
    assert float(scale) == 4.0
    torch.testing.assert_close(colours[:, 0], torch.tensor([0.5, 1.0, 0.0]))
    assert bool(((colours >= 0) & (colours <= 1)).all())
    _, scale = dp.override_colours(-means.abs(), torch.eye(4))
    assert float(scale) == 1.0
