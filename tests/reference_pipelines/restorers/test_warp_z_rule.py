"""The restorers' warp divides by depth with v2g's one rule (``v2g.cameras.perspective_divide``, MIN_DEPTH)."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.restorers.warp import reproject

import v2g
from v2g.cameras import MIN_DEPTH


@pytest.mark.parametrize(("dz", "in_front"), [(0.5 * MIN_DEPTH, False), (2 * MIN_DEPTH, True), (0.5, True)])
def test_reproject_in_front_rule(dz: float, in_front: bool) -> None:
    K = torch.tensor([[10.0, 0, 2], [0, 10.0, 2], [0, 0, 1]], dtype=torch.float64)
    src = v2g.Cameras(K, torch.eye(4, dtype=torch.float64), 4, 4)
    w2c = torch.eye(4, dtype=torch.float64)
    w2c[2, 3] = dz - 1.0  # the target camera 1 - dz in front of the source: depth 1 lands at target z = dz
    uv, z, valid = reproject(torch.ones(1, 1, 4, 4, dtype=torch.float64), src, v2g.Cameras(K, w2c, 4, 4))
    assert torch.allclose(z, torch.full_like(z, dz)) and bool(valid.all()) is in_front
    assert torch.isfinite(uv).all()
