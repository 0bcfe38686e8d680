"""Shared builders for the core tests."""

from __future__ import annotations

import math

import torch

import v2g


def look_cameras(n: int, height: int = 12, width: int = 16, *, dtype: torch.dtype = torch.float64,
                 step: float = 0.1, yaw: float = 0.02, cx_shift: float = 0.0) -> v2g.Cameras:
    """n cameras translating along +x with a small yaw, off-centre principal point when cx_shift != 0."""
    f = 0.9 * width
    K = torch.tensor([[f, 0.0, width / 2 + cx_shift], [0.0, 1.1 * f, height / 2 - cx_shift / 2], [0.0, 0.0, 1.0]],
                     dtype=dtype)
    c2ws = []
    for k in range(n):
        c, s = math.cos(yaw * k), math.sin(yaw * k)
        c2w = torch.eye(4, dtype=dtype)
        c2w[:3, :3] = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=dtype)
        c2w[:3, 3] = torch.tensor([step * k, 0.03 * k, 0.01 * k], dtype=dtype)
        c2ws.append(c2w)
    return v2g.Cameras.from_c2w(K.expand(n, 3, 3).clone(), torch.stack(c2ws), height, width)
