"""The gsplat backend's logic on CPU: argument mapping, layout conversion, lazy import and its errors; and, where gsplat
is importable, our projection against the pieces of gsplat's ``_torch_impl`` that run on CPU."""

from __future__ import annotations

import sys

import pytest
import torch
from v2g.reference_pipelines.render import cuda as cuda_backend
from v2g.reference_pipelines.render import make_renderer
from v2g.reference_pipelines.render.cpu import CpuRenderer
from v2g.reference_pipelines.render.cuda import GsplatRenderer, convert_gsplat_outputs
from v2g.reference_pipelines.render.projection import project_gaussians, quat_scale_to_covar

from v2g.errors import DeviceError, MissingDependencyError, ShapeError

from .render_helpers import make_cameras, make_scene

W, H = 19, 13


class FakeRasterization:
    """Stands in for ``gsplat.rasterization``: records its arguments and answers in gsplat's layout, computed with
    our CPU renderer (so a correct wrapper must give back exactly the CPU renderer's output)."""

    def __init__(self, per_axis_radii: bool = True) -> None:
        self.kwargs: dict = {}
        self.per_axis = per_axis_radii

    def __call__(self, **kw):
        self.kwargs = kw
        out = CpuRenderer()(
            kw["means"], kw["quats"], kw["scales"], kw["opacities"], kw["colors"], kw["viewmats"], kw["Ks"],
            kw["width"], kw["height"], sh_degree=kw["sh_degree"], backgrounds=kw["backgrounds"],
            near_plane=kw["near_plane"], far_plane=kw["far_plane"],
        )  # fmt: skip
        # gsplat "RGB+ED": [C, H, W, 4] with the expected depth sum(w z) / max(alpha, 1e-10); alpha [C, H, W, 1].
        acc_depth = out.depth * out.alpha
        ed = acc_depth / out.alpha.clamp_min(1e-10)
        colors = torch.cat([out.rgb, ed], dim=1).permute(0, 2, 3, 1)
        alphas = out.alpha.permute(0, 2, 3, 1)
        radii = out.radii[..., None].expand(*out.radii.shape, 2) if self.per_axis else out.radii
        return colors, alphas, {"means2d": out.means2d, "radii": radii, "width": kw["width"]}


@pytest.mark.parametrize("per_axis", [True, False])
def test_wrapper_round_trip_equals_cpu_backend(per_axis: bool) -> None:
    m, q, s, o, c = make_scene(15, seed=3, sh_k=9)
    vm, ks = make_cameras(2, W, H)
    bg = torch.rand(2, 3, dtype=torch.float64)
    fake = FakeRasterization(per_axis)
    got = GsplatRenderer(rasterization=fake)(
        m, q, s, o, c, vm, ks, W, H, sh_degree=2, backgrounds=bg, far_plane=50.0
    )
    want = CpuRenderer()(m, q, s, o, c, vm, ks, W, H, sh_degree=2, backgrounds=bg, far_plane=50.0)
    for name in ("rgb", "depth", "alpha", "means2d", "radii"):
        torch.testing.assert_close(getattr(got, name), getattr(want, name), atol=1e-12, rtol=0)
    assert got.radii.dtype == torch.int32 and got.rgb.shape == (2, 3, H, W)
    assert (got.width, got.height) == (W, H)
    kw = fake.kwargs
    assert kw["render_mode"] == "RGB+ED" and kw["packed"] is False and kw["rasterize_mode"] == "classic"
    assert kw["eps2d"] == 0.3 and kw["radius_clip"] == 0.0 and kw["camera_model"] == "pinhole"
    assert kw["sh_degree"] == 2 and kw["far_plane"] == 50.0 and kw["near_plane"] == 0.01
    assert kw["backgrounds"] is bg and kw["colors"] is c


def test_depth_is_zeroed_where_alpha_is_tiny() -> None:
    colors = torch.zeros(1, 2, 3, 4)
    colors[..., 3] = 7.0  # gsplat's ED where alpha ~ 0 is whatever sum(w z) / 1e-10 gives
    alphas = torch.zeros(1, 2, 3, 1)
    alphas[0, 0, 0, 0] = 0.5
    meta = {"means2d": torch.zeros(1, 4, 2), "radii": torch.zeros(1, 4, 2, dtype=torch.int32)}
    out = convert_gsplat_outputs(colors, alphas, meta, 3, 2)
    assert out.depth[0, 0, 0, 0] == 7.0 and out.depth.sum() == 7.0
    assert out.rgb.shape == (1, 3, 2, 3) and out.radii.shape == (1, 4)


def test_wrong_gsplat_layout_is_reported() -> None:
    meta = {"means2d": torch.zeros(1, 4, 2), "radii": torch.zeros(1, 4)}
    with pytest.raises(
        ShapeError, match=r"expected render_colors \(C, 2, 3, 4\).*from render_mode 'RGB\+ED'"
    ):
        convert_gsplat_outputs(torch.zeros(1, 2, 3, 3), torch.zeros(1, 2, 3, 1), meta, 3, 2)


def test_missing_gsplat_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gsplat", None)  # makes `import gsplat` raise ImportError
    with pytest.raises(MissingDependencyError, match=r"pip install 'v2g\[cuda\]' \(gsplat \+ packaging\)"):
        make_renderer("cuda")
    assert make_renderer("auto").__class__.__name__ == "CpuRenderer"


def test_real_gsplat_refuses_cpu_tensors(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cuda_backend, "import_gsplat_rasterization", lambda: FakeRasterization())
    render = GsplatRenderer()
    m, q, s, o, c = make_scene(3, seed=0, dtype=torch.float32)
    vm, ks = make_cameras(1, W, H, dtype=torch.float32)
    with pytest.raises(DeviceError, match=r"gsplat renders CUDA tensors only, got tensors on cpu"):
        render(m, q, s, o, c, vm, ks, W, H)


def test_projection_matches_gsplat_torch_impl() -> None:
    torch_impl = pytest.importorskip("gsplat.cuda._torch_impl")
    m, q, s, o, _ = make_scene(60, seed=5, scale=0.2)
    vm, ks = make_cameras(3, W, H)
    covars = quat_scale_to_covar(q, s)
    theirs_cov, _ = torch_impl._quat_scale_to_covar_preci(q, s, compute_preci=False)
    torch.testing.assert_close(covars, theirs_cov, atol=1e-12, rtol=0)
    radii, means2d, depths, conics, _ = torch_impl._fully_fused_projection(m, covars, vm, ks, W, H)
    ours = project_gaussians(m, covars, torch.ones_like(o), vm, ks, W, H)
    vis = (radii > 0).all(-1) if radii.ndim == 3 else radii > 0
    torch.testing.assert_close(ours.means2d[vis], means2d[vis], atol=1e-9, rtol=0)
    torch.testing.assert_close(ours.conics[vis], conics[vis], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(ours.depths, depths, atol=1e-12, rtol=0)
