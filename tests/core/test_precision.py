"""Mixed precision: the geometry runs in float32 under autocast and for half-precision depth.

Tolerances: under autocast the loss and gradient equal the float32 run (the same float32 arithmetic; 1e-6
relative). A bf16 / fp16 depth is compared with the float32 run on the same (rounded) depth values: the loss to 1e-6
relative, the gradient, which comes back in the depth's dtype, to that dtype's rounding (bf16: 2^-8, fp16: 2^-11
relative, plus an absolute floor of 1e-3 of the largest gradient; fp16 with the usual 2^16 loss scale).
"""

from __future__ import annotations

import math

import pytest
import torch

import v2g
from tests.core.conftest import ExactTeacher, indexed_frames

H, W = 24, 400  # wider than 256 px: bf16 pixel coordinates are no longer exact there


def _cameras(n: int = 3) -> v2g.Cameras:
    K = torch.tensor([[300.0, 0.0, W / 2], [0.0, 300.0, H / 2], [0.0, 0.0, 1.0]])
    c2w = torch.eye(4).repeat(n, 1, 1)
    c2w[:, 0, 3] = 0.05 * torch.arange(n)
    return v2g.Cameras.from_c2w(K.expand(n, 3, 3).clone(), c2w, H, W)


@pytest.fixture(scope="module")
def reg() -> v2g.V2GRegularizer:
    cams = _cameras()
    out = v2g.V2GRegularizer(v2g.V2GConfig(warmup_updates=0), teacher=ExactTeacher(cams, 3.0))
    out.add_clip(indexed_frames(3, H, W), cams, clip_id="p")
    return out


def _loss_and_grad(
    reg: v2g.V2GRegularizer, depth: torch.Tensor, autocast: torch.dtype | None = None, grad_scale: float = 1.0
):
    pair = v2g.V2GPair("p", 0, 1, reg._clips["p"].given[0], reg._clips["p"].given[1])
    depth = depth.clone().requires_grad_()
    if autocast is None:
        out = reg.loss_from_depths(pair, depth, depth.detach() * 0 + 3.0)
    else:
        with torch.autocast("cpu", dtype=autocast):
            out = reg.loss_from_depths(pair, depth, depth.detach() * 0 + 3.0)
    (out.loss * grad_scale).backward()
    return out.info["raw_loss"], depth.grad.float() / grad_scale, depth.grad.dtype


def _autocast_dtypes() -> list[torch.dtype]:
    dtypes = [torch.bfloat16]
    try:
        with torch.autocast("cpu", dtype=torch.float16):
            torch.ones(2, 2) @ torch.ones(2, 2)
        dtypes.append(torch.float16)
    except (RuntimeError, AssertionError):  # this CPU build has no fp16 autocast
        pass
    return dtypes


@pytest.mark.parametrize("dtype", _autocast_dtypes())
def test_autocast_matches_float32(reg, dtype):
    exact = torch.full((1, 1, H, W), 3.0)
    loss, _, _ = _loss_and_grad(reg, exact, autocast=dtype)
    assert loss < 1e-4  # the exact depth: bf16 pixel rays gave 0.7 here
    wrong = torch.full((1, 1, H, W), 2.4)
    ref_loss, ref_grad, _ = _loss_and_grad(reg, wrong)
    loss, grad, _ = _loss_and_grad(reg, wrong, autocast=dtype)
    assert ref_loss > 1e-2 and loss == pytest.approx(ref_loss, rel=1e-6)
    assert torch.allclose(grad, ref_grad, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize(("dtype", "rtol"), [(torch.bfloat16, 2.0**-8), (torch.float16, 2.0**-11)])
def test_half_precision_depth_is_accepted_and_gets_its_own_gradient_dtype(reg, dtype, rtol):
    wrong = (2.4 + 0.3 * torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(0))).to(dtype)
    # per-pixel gradients (~1e-6 here) are subnormal in fp16: as in any fp16 training, a loss scale (GradScaler's
    # 2^16) keeps them representable
    loss, grad, grad_dtype = _loss_and_grad(reg, wrong, grad_scale=2.0**16)
    ref_loss, ref_grad, _ = _loss_and_grad(reg, wrong.float())
    assert grad_dtype == dtype and loss == pytest.approx(ref_loss, rel=1e-6)
    floor = 1e-3 * float(ref_grad.abs().max())
    assert torch.allclose(grad, ref_grad, rtol=rtol, atol=floor)


def test_half_precision_cameras_and_depth_in_the_public_geometry():
    cams = _cameras()
    depth = torch.full((1, 1, H, W), 3.0)
    ref, valid_ref = v2g.geometry_induced_flow(depth, cams[0], cams[1])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        flow, valid = v2g.geometry_induced_flow(
            depth.bfloat16(), cams[0].to(dtype=torch.bfloat16), cams[1].to(dtype=torch.bfloat16)
        )
    assert flow.dtype == torch.float32 and torch.equal(valid, valid_ref)
    # bf16 cameras round K and the pose (2^-8 relative): the flow follows to that order, not to 0.7 px of rays
    assert (flow - ref).abs().max() < 0.05 * math.ceil(ref.abs().max())
    rays, _ = v2g.pair_rays(cams[0].to(dtype=torch.float16), cams[1].to(dtype=torch.float16))
    assert rays.dtype == torch.float32 and torch.isfinite(rays).all()
