"""Shared builders for the adapter tests (poses, points)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch


@pytest.fixture(scope="package", autouse=True)
def _single_thread():
    """Tiny tensors: one thread is faster on a shared 2-core machine; restored for the other test folders."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(roll),
        math.sin(roll),
    )
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return ry @ rx @ rz


def w2c_from(yaw: float, pitch: float, roll: float, t: tuple[float, float, float]) -> np.ndarray:
    w2c = np.eye(4)
    w2c[:3, :3] = rotation(yaw, pitch, roll)
    w2c[:3, 3] = t
    return w2c


def points_in_front(
    w2c: np.ndarray, n: int = 50, seed: int = 0, depth: tuple[float, float] = (1.0, 6.0)
) -> torch.Tensor:
    """(n, 3) world points at camera depths in ``depth`` and inside a +-40 degree cone."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(*depth, n)
    xy = rng.uniform(-0.8, 0.8, (n, 2)) * z[:, None]
    cam = np.concatenate([xy, z[:, None]], axis=1)
    c2w = np.linalg.inv(w2c)
    return torch.tensor(cam @ c2w[:3, :3].T + c2w[:3, 3])


@pytest.fixture
def pose() -> np.ndarray:
    return w2c_from(0.3, -0.2, 0.1, (0.4, -0.3, 1.2))
