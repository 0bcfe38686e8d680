"""Separable box sums and dilations against PyTorch's pooling and a per-pixel loop."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from v2g._filters import box_sum, dilate


def _loop_box_sum(x: torch.Tensor, window: int) -> torch.Tensor:
    r = window // 2
    out = torch.zeros_like(x)
    h, w = x.shape[-2:]
    for i in range(h):
        for j in range(w):
            out[..., i, j] = x[..., max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1].sum(dim=(-2, -1))
    return out


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    window=st.sampled_from([1, 3, 5, 7]),
    seed=st.integers(0, 2**16),
)
def test_box_sum_matches_loop_and_avg_pool(h: int, w: int, window: int, seed: int) -> None:
    x = torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    got = box_sum(x, window)
    torch.testing.assert_close(got, _loop_box_sum(x, window), rtol=0, atol=1e-12)
    pooled = F.avg_pool2d(x, window, stride=1, padding=window // 2, count_include_pad=True) * window**2
    torch.testing.assert_close(got, pooled, rtol=0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    radius=st.integers(0, 3),
    density=st.floats(0.0, 0.3),
    seed=st.integers(0, 2**16),
)
def test_dilate_is_chebyshev_distance(h: int, w: int, radius: int, density: float, seed: int) -> None:
    mask = torch.rand(1, 1, h, w, generator=torch.Generator().manual_seed(seed)) < density
    got = dilate(mask, radius)
    assert got.dtype == torch.bool and got.shape == mask.shape
    ii, jj = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    on = mask[0, 0].nonzero()
    want = torch.zeros(h, w, dtype=torch.bool)
    for i, j in on.tolist():
        want |= torch.maximum((ii - i).abs(), (jj - j).abs()) <= radius
    assert torch.equal(got[0, 0], want)


def test_dilate_leaves_the_input_alone() -> None:
    mask = torch.zeros(1, 1, 5, 5, dtype=torch.bool)
    mask[0, 0, 2, 2] = True
    before = mask.clone()
    assert int(dilate(mask, 1).sum()) == 9
    assert torch.equal(mask, before)
