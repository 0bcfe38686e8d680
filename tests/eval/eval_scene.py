"""A tiny analytic scene for the v2g.eval tests: planes seen by pinhole cameras, with exact depth maps.

Depth maps are computed by ray-plane intersection through each pixel centre (j + 0.5), independently of
v2g.eval.projection, so they test its conventions rather than repeat them.
"""

from __future__ import annotations

import torch


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> torch.Tensor:
    """(3, 3) float64 K."""
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)


def look_at(centre: list[float], target: list[float], up: list[float] = (0.0, -1.0, 0.0)) -> torch.Tensor:
    """(4, 4) float64 world-to-camera, OpenCV axes (z towards ``target``, y roughly along ``up``)."""
    c = torch.tensor(centre, dtype=torch.float64)
    z = torch.tensor(target, dtype=torch.float64) - c
    z = z / z.norm()
    x = torch.linalg.cross(-torch.tensor(up, dtype=torch.float64), z)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])  # rows: camera axes in world coordinates
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R
    T[:3, 3] = -R @ c
    return T


def plane_depth(
    K: torch.Tensor, w2c: torch.Tensor, normal: list[float], offset: float, h: int, w: int
) -> torch.Tensor:
    """Exact camera z-depth (1, 1, H, W) of the plane ``normal . X = offset`` at pixel centres (j + 0.5)."""
    n = torch.tensor(normal, dtype=torch.float64)
    R, t = w2c[:3, :3], w2c[:3, 3]
    centre = -R.T @ t
    jj, ii = torch.meshgrid(
        torch.arange(w, dtype=torch.float64), torch.arange(h, dtype=torch.float64), indexing="xy"
    )
    x = (jj + 0.5 - K[0, 2]) / K[0, 0]
    y = (ii + 0.5 - K[1, 2]) / K[1, 1]
    rays_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1)  # camera z = 1 along each ray
    rays_world = rays_cam @ R  # R^T r for row vectors
    s = (offset - n @ centre) / (rays_world @ n)
    return s[None, None]


def pixel_centre_points(
    K: torch.Tensor, w2c: torch.Tensor, depth: torch.Tensor, pixels: list[tuple[int, int]]
):
    """World points of the (row, col) pixel centres lifted with ``depth`` (1, 1, H, W), and their (u, v)."""
    R, t = w2c[:3, :3], w2c[:3, 3]
    uv, pts = [], []
    for i, j in pixels:
        z = depth[0, 0, i, j]
        u, v = j + 0.5, i + 0.5
        cam = torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
        pts.append(R.T @ (cam - t))
        uv.append([u, v])
    return torch.stack(pts), torch.tensor(uv, dtype=torch.float64)
