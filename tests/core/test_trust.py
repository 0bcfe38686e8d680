"""The trust mechanisms: arbitration, edge band, teacher resolution, calibrated confidence, gates in the regularizer,
and the paper preset."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import v2g
from tests.core.conftest import look_cameras
from v2g.arbitration import arbitration_weight, photometric_residual
from v2g.edges import depth_edge_band
from v2g.reliability import geometry_landing, trust_gates
from v2g.resolution import resample_flow, resize_frames


# -- arbitration -------------------------------------------------------------------------------------------------
def _slow_residual(source: np.ndarray, target: np.ndarray, landing: np.ndarray, window: int) -> np.ndarray:
    """Independent reference: per-pixel bilinear sample with zero outside, then a box mean over inside pixels."""
    _, H, W = source.shape
    Ht, Wt = target.shape[1:]
    per = np.zeros((H, W))
    inside = np.zeros((H, W), bool)
    for i in range(H):
        for j in range(W):
            u = min(max(landing[0, i, j], 0.5), Wt - 0.5) - 0.5  # pixel-index coordinates, border padding
            v = min(max(landing[1, i, j], 0.5), Ht - 0.5) - 0.5
            inside[i, j] = 0 <= landing[0, i, j] < Wt and 0 <= landing[1, i, j] < Ht
            x0, y0 = math.floor(u), math.floor(v)
            val = np.zeros(source.shape[0])
            for dy, wy in ((0, 1 - (v - y0)), (1, v - y0)):
                for dx, wx in ((0, 1 - (u - x0)), (1, u - x0)):
                    yy, xx = y0 + dy, x0 + dx
                    if 0 <= yy < Ht and 0 <= xx < Wt:
                        val += wy * wx * target[:, yy, xx]
            per[i, j] = np.abs(source[:, i, j] - val).mean() if inside[i, j] else 0.0
    out = np.zeros((H, W))
    r = window // 2
    for i in range(H):
        for j in range(W):
            sl = (slice(max(0, i - r), i + r + 1), slice(max(0, j - r), j + r + 1))
            n = inside[sl].sum()
            out[i, j] = per[sl].sum() / n if n else 0.0
    return out


def test_photometric_residual_matches_a_slow_reference():
    g = torch.Generator().manual_seed(0)
    src, dst = (
        torch.rand(1, 3, 7, 9, generator=g, dtype=torch.float64),
        torch.rand(1, 3, 6, 8, generator=g, dtype=torch.float64),
    )
    landing = (
        v2g.pixel_grid(7, 9, dtype=torch.float64)
        + (torch.rand(1, 2, 7, 9, generator=g, dtype=torch.float64) - 0.5) * 6
    )
    for window in (1, 3):
        res, inside = photometric_residual(src, dst, landing, window=window)
        ref = _slow_residual(src[0].numpy(), dst[0].numpy(), landing[0].numpy(), window)
        np.testing.assert_allclose(res[0, 0].numpy(), ref, atol=1e-12)
    assert 0 < inside.float().mean() < 1


def test_residual_is_zero_for_the_true_shift_and_positive_for_a_wrong_one():
    g = torch.Generator().manual_seed(1)
    tex = torch.rand(1, 3, 10, 20, generator=g)
    src, dst = tex[..., 2:14], tex[..., 0:12]  # dst(u) = src(u + 2): a source pixel lands 2 px to the right
    grid = v2g.pixel_grid(10, 12)
    shift = torch.tensor([2.0, 0.0]).view(1, 2, 1, 1)
    good, _ = photometric_residual(src, dst, grid + shift)
    bad, _ = photometric_residual(src, dst, grid)
    assert float(good[..., :, 1:9].abs().max()) < 1e-6 and float(bad[..., :, 1:9].mean()) > 0.1


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=1, max_size=20), st.floats(1e-4, 0.5))
def test_agreement_never_counts_as_trust(values, margin):
    r = torch.tensor(values, dtype=torch.float64).view(1, 1, 1, -1)
    assert float(arbitration_weight(r, r, margin=margin).abs().max()) == 0.0
    # and a teacher no better than the geometry by the margin gets nothing either
    assert float(arbitration_weight(r, r + 0.999 * margin, margin=margin).max()) == 0.0


def test_arbitration_weight_values_and_gradcheck():
    r_g = torch.tensor([0.10, 0.10, 0.10, 0.10, 0.02], dtype=torch.float64).view(1, 1, 1, 5)
    r_t = torch.tensor([0.10, 0.09, 0.085, 0.05, 0.10], dtype=torch.float64).view(1, 1, 1, 5)
    w = arbitration_weight(r_t, r_g, margin=0.01)
    np.testing.assert_allclose(w.flatten().numpy(), [0.0, 0.0, 0.5, 1.0, 0.0], atol=1e-12)
    a = torch.tensor([[[[0.025, 0.03]]]], dtype=torch.float64, requires_grad=True)  # strictly inside the ramp
    b = torch.tensor([[[[0.04, 0.047]]]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, y: arbitration_weight(x, y, margin=0.01), (a, b))
    with pytest.raises(v2g.ConfigError, match="margin > 0"):
        arbitration_weight(r_t, r_g, margin=0.0)


# -- edges -------------------------------------------------------------------------------------------------------
def test_depth_edge_band_of_a_step():
    d = torch.full((1, 1, 5, 10), 2.0)
    d[..., 5:] = 4.0  # a jump between columns 4 and 5
    for radius, cols in ((0, {4, 5}), (1, {3, 4, 5, 6}), (2, {2, 3, 4, 5, 6, 7})):
        band = depth_edge_band(d, rtol=0.1, radius=radius)[0, 0]
        assert {c for c in range(10) if bool(band[:, c].all())} == cols
        assert not band[:, [c for c in range(10) if c not in cols]].any()
    d[0, 0, 0, 0] = 0.0  # an empty pixel next to valid ones is an edge too
    band = depth_edge_band(d, rtol=0.1, radius=0)[0, 0]
    assert bool(band[0, 0]) and bool(band[0, 1]) and bool(band[1, 0]) and not bool(band[1, 1])
    slope = torch.linspace(2.0, 2.5, 10).view(1, 1, 1, 10).expand(1, 1, 5, 10)  # 2.5 % per pixel < 10 %
    assert not depth_edge_band(slope, rtol=0.1, radius=2).any()


# -- the teacher at the restorer's resolution ------------------------------------------------------------------
def test_resample_flow_is_exact_for_affine_flow_under_the_pixel_centre_convention():
    fine = v2g.pixel_grid(24, 40, dtype=torch.float64)
    A = torch.tensor([[0.03, -0.01], [0.02, 0.05]], dtype=torch.float64)
    c = torch.tensor([1.5, -2.0], dtype=torch.float64).view(1, 2, 1, 1)
    flow_fine = torch.einsum("ij,bjhw->bihw", A, fine) + c
    coarse = resample_flow(flow_fine, 12, 20)
    p = v2g.pixel_grid(12, 20, dtype=torch.float64)
    s = torch.tensor([2.0, 2.0], dtype=torch.float64).view(1, 2, 1, 1)
    expected = (torch.einsum("ij,bjhw->bihw", A, p * s) + c) / s
    np.testing.assert_allclose(coarse.numpy(), expected.numpy(), atol=1e-12)
    assert resample_flow(flow_fine, 24, 40) is flow_fine


def test_resampled_fine_flow_equals_the_coarse_geometric_flow():
    cams = look_cameras(2, 24, 32, step=0.2, yaw=0.05)
    fine = cams.resize(72, 96)  # a 3x restorer
    flow_f, _ = v2g.geometry_induced_flow(
        torch.full((1, 1, 72, 96), 3.0, dtype=torch.float64), fine[0], fine[1]
    )
    flow_c, _ = v2g.geometry_induced_flow(
        torch.full((1, 1, 24, 32), 3.0, dtype=torch.float64), cams[0], cams[1]
    )
    np.testing.assert_allclose(resample_flow(flow_f, 24, 32).numpy(), flow_c.numpy(), atol=2e-3)
    frames = torch.rand(2, 3, 72, 96)
    np.testing.assert_allclose(
        resize_frames(frames, 24, 32).numpy(), frames.view(2, 3, 24, 3, 32, 3).mean((3, 5)).numpy(), atol=1e-6
    )


class _PlaneWorld:
    """A textured world plane z = 3 seen by translating cameras: frames, true depths and the exact teacher."""

    def __init__(self, cams: v2g.Cameras) -> None:
        self.cams = cams

    def render(self, cams: v2g.Cameras) -> tuple[torch.Tensor, torch.Tensor]:
        grid = v2g.pixel_grid(cams.height, cams.width, dtype=torch.float64)
        hom = torch.cat([grid, torch.ones_like(grid[:, :1])], 1).flatten(2)  # (1, 3, HW)
        rays = cams.c2w[:, :3, :3] @ torch.linalg.inv(cams.K) @ hom  # (T, 3, HW) world rays with camera z = 1
        centre = cams.centers[:, :, None]
        t = (3.0 - centre[:, 2:3]) / rays[:, 2:3]  # world z of the plane
        pts = centre + t * rays
        x, y = pts[:, 0], pts[:, 1]
        rgb = torch.stack(
            [
                0.5 + 0.4 * torch.sin(2.5 * x) * torch.cos(2 * y),
                0.5 + 0.4 * torch.sin(3 * y + x),
                0.5 + 0.3 * torch.cos(2.5 * x - 1.5 * y),
            ],
            1,
        )  # smooth at 0.1 m per pixel
        depth = (cams.w2c[:, 2:3, :3] @ pts + cams.w2c[:, 2:3, 3:]).view(-1, 1, cams.height, cams.width)
        return rgb.view(-1, 3, cams.height, cams.width).float(), depth

    def teacher(self, fine: v2g.Cameras):
        frames, depth = self.render(fine)

        def index(image: torch.Tensor) -> int:
            return int((frames - image).abs().flatten(1).amax(1).argmin())

        def flows(images_a, images_b):
            out = []
            for a, b in zip(images_a, images_b):
                i, j = index(a), index(b)
                rays, offset = v2g.flow.pair_rays(fine[i], fine[j])  # unmasked, as a real teacher's flow
                uv, _ = geometry_landing(depth[i : i + 1], rays, offset, (fine.height, fine.width))
                out.append((uv - v2g.pixel_grid(fine.height, fine.width, dtype=uv.dtype)).float())
            return torch.cat(out)

        return flows


def _plane_regularizer(config: v2g.V2GConfig, fine_factor: int = 1):
    cams = look_cameras(3, 24, 32, dtype=torch.float64, step=0.25, yaw=0.0)
    world = _PlaneWorld(cams)
    fine = cams.resize(24 * fine_factor, 32 * fine_factor)
    frames, _ = world.render(fine)
    reg = v2g.V2GRegularizer(config, teacher=world.teacher(fine))
    reg.add_clip(frames, cams, clip_id="c")
    return reg, world, cams


def test_regularizer_takes_restorer_resolution_frames():
    cfg = v2g.V2GConfig(
        reference_width=None,
        warmup_updates=0,
        arbitration_margin=None,
        edge_rtol=None,
        reliability_weight=False,
    )
    reg, world, cams = _plane_regularizer(cfg, fine_factor=2)
    _, depth = world.render(cams)
    pair = reg.sample_pair()
    out = reg.loss_from_depths(
        pair, depth[pair.src : pair.src + 1].float().requires_grad_(), depth[pair.dst : pair.dst + 1].float()
    )
    assert out.info["skipped"] is None and out.info["raw_loss"] < 1e-5 and out.info["valid_fraction"] > 0.5


# -- the gates in the regularizer --------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=1, max_size=20), st.floats(1e-4, 0.5), st.floats(1e-3, 0.499))
def test_relative_margin_only_ever_removes_trust(values, margin, relative):
    r_g = torch.tensor(values, dtype=torch.float64).view(1, 1, 1, -1)
    r_t = r_g * torch.linspace(0, 1, r_g.shape[-1], dtype=torch.float64).view(1, 1, 1, -1)
    plain = arbitration_weight(r_t, r_g, margin=margin)
    both = arbitration_weight(r_t, r_g, margin=margin, relative_margin=relative)
    assert bool((both <= plain + 1e-15).all()) and bool((both >= 0).all())
    assert float(arbitration_weight(r_g, r_g, margin=margin, relative_margin=relative).abs().max()) == 0.0
    # a teacher that wins by less than the fraction of the geometry's residual gets nothing
    assert (
        float(
            arbitration_weight(r_g * (1 - 0.999 * relative), r_g, margin=1e-9, relative_margin=relative).max()
        )
        == 0
    )


def test_relative_margin_values_and_gradcheck():
    # geometry residuals 0.2 everywhere; margin 0.01 (absolute ramp full from a lead of 0.02), k = 0.25 (ramp
    # from a lead of 0.05, full at 0.1): the relative ramp decides where the absolute one is already full
    r_g = torch.full((1, 1, 1, 5), 0.2, dtype=torch.float64)
    r_t = torch.tensor([0.2, 0.16, 0.125, 0.1, 0.05], dtype=torch.float64).view(1, 1, 1, 5)
    w = arbitration_weight(r_t, r_g, margin=0.01, relative_margin=0.25)
    np.testing.assert_allclose(w.flatten().numpy(), [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-12)
    # on a faint texture (r_G = 0.02) the absolute ramp decides: lead 0.015 gives (0.015 - 0.01) / 0.01 = 0.5,
    # while the relative ramp, (0.015 - 0.005) / 0.005, is already full
    faint = arbitration_weight(
        torch.tensor([[[[0.005]]]], dtype=torch.float64),
        torch.tensor([[[[0.02]]]], dtype=torch.float64),
        margin=0.01,
        relative_margin=0.25,
    )
    assert float(faint) == pytest.approx(0.5)
    # a geometry that explains the frame exactly (r_G = 0) is never overruled
    zero = torch.zeros(1, 1, 1, 1, dtype=torch.float64)
    assert float(arbitration_weight(zero, zero, margin=1e-3, relative_margin=0.25)) == 0.0
    a = torch.tensor([[[[0.11, 0.13]]]], dtype=torch.float64, requires_grad=True)  # inside both ramps
    b = torch.tensor([[[[0.2, 0.21]]]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda x, y: arbitration_weight(x, y, margin=0.01, relative_margin=0.25), (a, b)
    )
    for bad in (0.0, 0.5, -0.1):
        with pytest.raises(v2g.ConfigError, match="relative_margin"):
            arbitration_weight(r_t, r_g, margin=0.01, relative_margin=bad)
        with pytest.raises(v2g.ConfigError, match="arbitration_relative_margin"):
            v2g.V2GConfig(arbitration_relative_margin=bad)
    with pytest.raises(v2g.ConfigError, match="arbitration_margin=None"):
        v2g.V2GConfig(arbitration_margin=None, arbitration_relative_margin=0.3)


def test_relative_margin_reaches_the_regularizer_and_only_removes_weight():
    cfg = v2g.V2GConfig.trust(reference_width=None, warmup_updates=0, edge_rtol=None)
    assert cfg.arbitration_relative_margin is None  # opt-in
    plain, world, cams = _plane_regularizer(cfg)
    strict, _, _ = _plane_regularizer(dataclasses.replace(cfg, arbitration_relative_margin=0.45))
    _, depth = world.render(cams)
    pair = plain.sample_pair()
    wrong = (depth[pair.src : pair.src + 1] * 0.8).float()
    target = depth[pair.dst : pair.dst + 1].float()
    a = plain.loss_from_depths(pair, wrong.clone().requires_grad_(), target)
    b = strict.loss_from_depths(pair, wrong.clone().requires_grad_(), target)
    assert a.info["skipped"] is None
    assert b.info["arbitration_coverage"] <= a.info["arbitration_coverage"]
    assert b.info["reliability"] < a.info["reliability"]  # k = 0.45 leaves full trust only below 0.1 r_G


def test_gates_trust_the_teacher_only_where_it_beats_the_geometry():
    cfg = v2g.V2GConfig.trust(reference_width=None, warmup_updates=0, edge_rtol=None)
    reg, world, cams = _plane_regularizer(cfg)
    _, depth = world.render(cams)
    assert reg.cache_nbytes() == reg.num_pairs * 24 * 32 * 5 + 3 * 3 * 24 * 32  # + the uint8 frames
    pair = reg.sample_pair()
    # the true geometry explains the frames as well as the teacher: nothing to learn, nothing trusted
    same = reg.loss_from_depths(
        pair, depth[pair.src : pair.src + 1].float().requires_grad_(), depth[pair.dst : pair.dst + 1].float()
    )
    assert same.info["skipped"].startswith("no trusted pixel") and same.info["reliability"] == 0.0
    assert same.info["residual_teacher"] == pytest.approx(same.info["residual_geometry"], abs=2e-3)
    # a wrong geometry: the teacher wins, the gradient moves the depth towards the truth
    wrong = (depth[pair.src : pair.src + 1] * 0.8).float().requires_grad_(True)
    out = reg.loss_from_depths(pair, wrong, depth[pair.dst : pair.dst + 1].float())
    assert out.info["skipped"] is None and 0 < out.info["reliability"] <= 1
    assert out.info["residual_teacher"] < out.info["residual_geometry"]
    assert out.info["weight"] == pytest.approx(0.014 * out.info["reliability"])  # lambda x R (no warm-up)
    assert out.info["effective_weight"] == pytest.approx(out.info["weight"] * out.info["cap_scale"])
    for key in ("teacher_coverage", "geometry_coverage", "arbitration_coverage"):
        assert 0 <= out.info[key] <= 1
    assert out.info["edge_coverage"] is None  # that gate is off here
    out.loss.backward()
    assert float(wrong.grad.sum()) < 0  # loss falls as the (too small) depth grows
    # the paper's preset ignores all that: full weight, no gate
    paper, _, _ = _plane_regularizer(v2g.V2GConfig.paper(warmup_updates=0))
    p = paper.sample_pair()
    ref = paper.loss_from_depths(
        p, depth[p.src : p.src + 1].float().requires_grad_(), depth[p.dst : p.dst + 1].float()
    )
    assert ref.info["skipped"] is None and ref.info["reliability"] == 1.0 and ref.info["weight"] == 0.014


def test_trust_gates_edge_band_removes_weight_at_depth_edges():
    H, W = 8, 12
    weight = torch.ones(1, 1, H, W)
    grid = v2g.pixel_grid(H, W)
    depth = torch.full((1, 1, H, W), 2.0)
    depth[..., 6:] = 5.0
    ok = torch.ones(1, 1, H, W, dtype=torch.bool)
    gated, info = trust_gates(
        weight,
        grid,
        grid,
        ok,
        depth_src=depth,
        depth_dst=depth,
        arbitration_margin=None,
        edge_rtol=0.1,
        edge_radius=1,
    )
    assert (
        not gated[..., 4:8].any() and bool((gated[..., :4] == 1).all()) and bool((gated[..., 8:] == 1).all())
    )
    assert float(info["edge_coverage"]) == pytest.approx(4 / 12)
    assert float(info["kept_mass"] / info["base_mass"]) == pytest.approx(8 / 12)
    assert math.isnan(float(info["arbitration_coverage"]))  # the gate is off


def test_geometry_landing_matches_geometry_induced_flow():
    cams = look_cameras(2, 12, 16)
    depth = 2.0 + torch.rand(1, 1, 12, 16, dtype=torch.float64)
    rays, offset = v2g.flow.pair_rays(cams[0], cams[1])
    uv, ok = geometry_landing(depth, rays, offset, (12, 16))
    flow, valid = v2g.geometry_induced_flow(depth, cams[0], cams[1])
    assert torch.equal(ok, valid)
    np.testing.assert_allclose(
        (uv - v2g.pixel_grid(12, 16, dtype=torch.float64))[valid.expand(1, 2, 12, 16)],
        flow[valid.expand(1, 2, 12, 16)],
        atol=1e-10,
    )


# -- confidence and the paper preset -----------------------------------------------------------------------------
def test_calibrated_confidence_makes_the_cycle_limit_bite():
    H, W = 50, 80
    short = min(H, W)
    fw = torch.zeros(1, 2, H, W)
    for e_ratio, valid_cal, valid_tight in ((0.079, True, False), (0.081, False, False), (0.015, True, True)):
        bw = torch.zeros(1, 2, H, W)
        bw[:, 0] = e_ratio * short  # cycle error e at zero magnitude
        v_cal, c_cal = v2g.teacher_reliability(fw, bw, cycle_sigma_ratio=None)
        v_tight, _ = v2g.teacher_reliability(fw, bw, cycle_sigma_ratio=0.02)
        assert bool(v_cal[0, 0, 10, 10]) is valid_cal and bool(v_tight[0, 0, 10, 10]) is valid_tight
        if valid_cal:
            assert float(c_cal[0, 0, 10, 10]) == pytest.approx(0.4 ** (e_ratio / 0.08), rel=1e-4)
    assert v2g.V2GConfig(cycle_sigma_ratio=None).cycle_sigma == pytest.approx(0.08 / math.log(2.5))


def test_paper_preset_is_appendix_b():
    p = v2g.V2GConfig.paper()
    assert (p.lambda_v2g, p.warmup_updates, p.cap_ratio, p.gamma, p.beta, p.eps) == (
        0.014,
        100,
        0.9,
        1.5,
        1.0,
        1e-6,
    )
    assert (p.max_flow_px, p.cycle_ratio, p.min_confidence, p.strides) == (96.0, 0.08, 0.4, (1, 2))
    assert p.reference_width is None  # "teacher and student flows are measured in pixels"
    assert (
        p.bidirectional is False
    )  # "the forward flow serves as teacher supervision, the reverse only the cycle"
    assert p.arbitration_margin is None and p.edge_rtol is None and p.reliability_weight is False
    assert p.cycle_sigma_ratio is None  # the 0.08 min(H, W) limit is the one that bites
    assert v2g.V2GConfig.paper(seed=3).seed == 3
    t = v2g.V2GConfig.trust()
    assert (t.arbitration_margin, t.edge_rtol, t.reliability_weight) == (0.01, 0.1, True)
    assert v2g.V2GConfig() == t  # the gates are the defaults (docs/bench.md, full schedule)
    u = v2g.V2GConfig.ungated(seed=2)
    assert (u.arbitration_margin, u.edge_rtol, u.reliability_weight, u.seed) == (None, None, False, 2)
    assert u.infinity_parallax_px is None and p.infinity_parallax_px is None
    assert u.axial_extent is None and p.axial_extent is None  # the paper draws every pair that moved
    assert v2g.V2GConfig().axial_extent is None  # opt-in: measured, not adopted (docs/core.md)
    assert (v2g.V2GConfig().infinity_parallax_px, v2g.V2GConfig().infinity_radius) == (0.5, 0)
    assert u == v2g.V2GConfig(
        arbitration_margin=None,
        edge_rtol=None,
        reliability_weight=False,
        infinity_parallax_px=None,
        seed=2,
    )
    assert v2g.V2GConfig.from_dict(p.to_dict()) == p
    with pytest.raises(v2g.ConfigError, match="arbitration_window"):
        v2g.V2GConfig(arbitration_window=2)
    with pytest.raises(v2g.ConfigError, match="edge_rtol > 0"):
        v2g.V2GConfig(edge_rtol=0.0)
