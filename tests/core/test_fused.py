"""The regularizer's fused fast path against the public reference functions (values and gradients)."""

from __future__ import annotations

import pytest
import torch

import v2g
from tests.core.conftest import look_cameras
from v2g._fused import fused_v2g_loss


def _inputs(seed: int, dtype=torch.float64, h: int = 12, w: int = 16):
    g = torch.Generator().manual_seed(seed)
    cams = look_cameras(2, h, w, dtype=dtype, step=0.15)
    depth = 1.0 + 2.0 * torch.rand(1, 1, h, w, generator=g, dtype=dtype)
    depth[0, 0, 0, :3] = torch.tensor([float("nan"), -1.0, 0.0], dtype=dtype)
    depth_dst = 1.0 + 2.0 * torch.rand(1, 1, h, w, generator=g, dtype=dtype)
    depth_dst[..., 5:8, 4:9] = 0.8  # an occluder
    depth_dst[..., 0, :] = 0.0  # empty target pixels occlude nothing
    teacher = 3.0 * torch.randn(1, 2, h, w, generator=g, dtype=dtype)
    valid_t = torch.rand(1, 1, h, w, generator=g) > 0.2
    conf = torch.where(valid_t, 0.4 + 0.6 * torch.rand(1, 1, h, w, generator=g, dtype=dtype), 0.0)
    return cams, depth, depth_dst, teacher, valid_t, conf


def _reference(depth, cams, depth_dst, teacher, valid_t, conf, scale, beta=1.0, gamma=1.5):
    student, valid_g = v2g.geometry_induced_flow(depth, cams[0], cams[1], depth_dst)
    weight = v2g.reliability_weight(valid_t, valid_g, conf, gamma).to(depth.dtype)
    return v2g.v2g_loss(student * scale, teacher * scale, weight, beta=beta), int((weight > 0).sum())


def _fused(depth, cams, depth_dst, teacher, valid_t, conf, scale, beta=1.0, gamma=1.5):
    rays, offset = v2g.pair_rays(cams[0], cams[1])
    target = v2g.pixel_grid(cams.height, cams.width, dtype=depth.dtype) + teacher
    weight = torch.where(valid_t, conf.pow(gamma), 0.0)
    return fused_v2g_loss(
        depth,
        rays,
        offset,
        target,
        weight,
        (cams.height, cams.width),
        depth_dst,
        scale=scale,
        beta=beta,
        eps=1e-6,
        occlusion_rtol=v2g.DEFAULT_OCCLUSION_RTOL,
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("scale", [1.0, 45.0])
@pytest.mark.parametrize("with_target", [True, False])
def test_fused_matches_reference_value_and_gradient(seed, scale, with_target):
    cams, depth, depth_dst, teacher, valid_t, conf = _inputs(seed)
    dst = depth_dst if with_target else None
    d_ref = depth.clone().requires_grad_()
    d_fast = depth.clone().requires_grad_()
    ref, n_ref = _reference(d_ref, cams, dst, teacher, valid_t, conf, scale)
    fast, n_fast, nonfinite = _fused(d_fast, cams, dst, teacher, valid_t, conf, scale)
    assert n_ref == int(n_fast) and n_ref > 0 and int(nonfinite) == 1
    assert torch.allclose(ref, fast, rtol=1e-9, atol=1e-12)  # float64 summation order
    (ref * 3.0).backward()
    (fast * 3.0).backward()
    assert torch.allclose(d_ref.grad, d_fast.grad, rtol=1e-6, atol=1e-10)  # cancellation at scale 45


def test_fused_gradcheck_float64():
    cams, depth, depth_dst, teacher, valid_t, conf = _inputs(5, h=5, w=6)
    depth = depth.nan_to_num(2.0).clamp_min(1.0)
    flow, _ = v2g.geometry_induced_flow(depth, cams[0], cams[1])
    teacher = flow + 0.3 + 0.2 * torch.randn_like(flow)  # residuals away from the Smooth-L1 kink at 1 px
    rays, offset = v2g.pair_rays(cams[0], cams[1])
    target = v2g.pixel_grid(5, 6, dtype=torch.float64) + teacher
    weight = torch.where(valid_t, conf.pow(1.5), 0.0)

    def fn(d):
        return fused_v2g_loss(
            d, rays, offset, target, weight, (5, 6), None, scale=2.0, beta=1.0, eps=1e-6, occlusion_rtol=0.05
        )[0]

    torch.autograd.gradcheck(fn, (depth.requires_grad_(),))


def test_all_invalid_is_a_differentiable_zero():
    cams, depth, depth_dst, teacher, valid_t, conf = _inputs(0)
    d = depth.clone().requires_grad_()
    loss, count, _ = _fused(d, cams, None, teacher, torch.zeros_like(valid_t), conf, 1.0)
    loss.backward()
    assert loss.item() == 0.0 and int(count) == 0 and torch.equal(d.grad, torch.zeros_like(d))


def _tie_scene(dtype=torch.float64):
    """x-translation by exactly 0.5 px at depth 1: every landing point lies on a pixel edge (u' = j + 1)."""
    K = torch.tensor([[32.0, 0.0, 8.0], [0.0, 32.0, 6.0], [0.0, 0.0, 1.0]], dtype=dtype)
    w2c = torch.eye(4, dtype=dtype)
    w2c[0, 3] = 2.0**-6  # 32 px * 2^-6 / depth 1 = 0.5 px to the right
    src = v2g.Cameras(K, torch.eye(4, dtype=dtype), 12, 16)
    return src, v2g.Cameras(K, w2c, 12, 16)


def test_plain_and_fused_share_the_nearest_pixel_and_nan_rules():
    src, dst = _tie_scene()
    depth = torch.ones(1, 1, 12, 16, dtype=torch.float64)
    target_depth = torch.full((1, 1, 12, 16), 2.0, dtype=torch.float64)
    target_depth[..., 1::2] = 0.5  # odd columns occlude, even ones do not
    target_depth[..., 0, :] = float("nan")  # NaN, +inf and 0 occlude nothing, in both paths
    target_depth[..., 1, :] = float("inf")
    target_depth[..., 2, :] = 0.0
    flow, valid = v2g.geometry_induced_flow(depth, src, dst, target_depth)
    assert torch.allclose(flow[:, 0], torch.full_like(flow[:, 0], 0.5) * valid[:, 0])
    # u' = j + 1 reads pixel j + 1 (the pixel [j + 1, j + 2) contains it): odd j + 1 occludes
    column = torch.arange(16)
    expected = ((column + 1) % 2 == 0) & (column + 1 < 16)
    assert torch.equal(valid[0, 0, 5], expected) and valid[0, 0, :3, :15].all()
    rays, offset = v2g.pair_rays(src, dst)
    teacher = torch.where(valid, flow, 0.0)
    target = v2g.pixel_grid(12, 16, dtype=torch.float64) + teacher
    _, count, _ = fused_v2g_loss(
        depth,
        rays,
        offset,
        target,
        torch.ones_like(depth),
        (12, 16),
        target_depth,
        scale=1.0,
        beta=1.0,
        eps=1e-6,
        occlusion_rtol=0.05,
    )
    assert int(count) == int(valid.sum())


def test_nearest_index_is_exact_beyond_float32_integers():
    from v2g.flow import nearest_index

    uv = (
        torch.tensor([[[4999.5, 4999.0, 0.2]], [[4999.5, 4998.0, 3.9]]]).permute(1, 0, 2).unsqueeze(-1)
    )  # (1,2,3,1)
    index = nearest_index(uv.double(), 5000, 5000)
    assert index.view(-1).tolist() == [4999 * 5000 + 4999, 4998 * 5000 + 4999, 3 * 5000 + 0]  # > 2^24 exactly
    assert (
        float(torch.tensor(4999 * 5000 + 4999, dtype=torch.float32)) != 4999 * 5000 + 4999
    )  # float32 is not
    huge = nearest_index(torch.full((1, 2, 1, 1), 49_999.5, dtype=torch.float64), 50_000, 50_000)
    assert huge.dtype == torch.int64 and int(huge) == 50_000 * 50_000 - 1  # past 2^31: int64
    two = nearest_index(torch.zeros(2, 2, 1, 1), 5000, 5000)
    assert two.view(-1).tolist() == [0, 5000 * 5000]  # batch b reads its own image
