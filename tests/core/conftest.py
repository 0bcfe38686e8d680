"""Shared builders for the core tests."""

from __future__ import annotations

import math

import torch

import v2g


def look_cameras(
    n: int,
    height: int = 12,
    width: int = 16,
    *,
    dtype: torch.dtype = torch.float64,
    step: float = 0.1,
    yaw: float = 0.02,
    cx_shift: float = 0.0,
) -> v2g.Cameras:
    """n cameras translating along +x with a small yaw, off-centre principal point when cx_shift != 0."""
    f = 0.9 * width
    K = torch.tensor(
        [[f, 0.0, width / 2 + cx_shift], [0.0, 1.1 * f, height / 2 - cx_shift / 2], [0.0, 0.0, 1.0]],
        dtype=dtype,
    )
    c2ws = []
    for k in range(n):
        c, s = math.cos(yaw * k), math.sin(yaw * k)
        c2w = torch.eye(4, dtype=dtype)
        c2w[:3, :3] = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=dtype)
        c2w[:3, 3] = torch.tensor([step * k, 0.03 * k, 0.01 * k], dtype=dtype)
        c2ws.append(c2w)
    return v2g.Cameras.from_c2w(K.expand(n, 3, 3).clone(), torch.stack(c2ws), height, width)


def indexed_frames(n: int, h: int = 12, w: int = 16) -> torch.Tensor:
    """n textured frames in [0, 1] whose pixel (channel 0, row 0, column 0) carries the frame index as k / 255."""
    frames = 0.2 + 0.6 * torch.rand(n, 3, h, w, generator=torch.Generator().manual_seed(7))
    frames[:, 0, 0, 0] = torch.arange(n, dtype=torch.float32) / 255.0
    return frames


def frame_index(image: torch.Tensor) -> int:
    """The index :func:`indexed_frames` stored in a (3, H, W) frame."""
    return int((image[0, 0, 0] * 255.0).round())


class ExactTeacher:
    """Teacher that returns the true flow of a constant-depth scene (a stand-in for a perfect flow network); reads
    the frame indices from :func:`indexed_frames`."""

    def __init__(self, cameras: v2g.Cameras, depth: float) -> None:
        self.cameras, self.depth, self.calls = cameras, depth, 0

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        flows = []
        for a, b in zip(images_a, images_b):
            i, j = frame_index(a), frame_index(b)
            d = torch.full((1, 1, self.cameras.height, self.cameras.width), self.depth, dtype=torch.float64)
            flows.append(v2g.geometry_induced_flow(d, self.cameras[i], self.cameras[j])[0].float())
        return torch.cat(flows)
