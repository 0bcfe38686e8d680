"""PyTorch3D-, nerfstudio- and CameraInfo-style camera doubles with their own projection formulas (hosts.md 2.2,
4.1, 5, 8.4, 8.6); nothing here comes from host code or from v2g.adapters."""

from __future__ import annotations

from types import SimpleNamespace
from typing import NamedTuple

import numpy as np
import torch


class CameraInfo(NamedTuple):
    """GenFusion/GSFixer utils/camera_utils.py L30-38 field list."""

    uid: int
    colmapid: int
    K: np.ndarray
    w2c: np.ndarray
    image_name: str
    image_path: str
    width: int
    height: int


def viewcrafter_pytorch3d_cameras(
    c2ws: torch.Tensor,
    focals: torch.Tensor,
    pps: torch.Tensor,
    height: int,
    width: int,
    *,
    in_ndc: bool = False,
) -> SimpleNamespace:
    """ViewCrafter's construction (pvd_utils.py L250-259 as hosts.md 4.1 states it) from OpenCV c2ws (B, 4, 4).

    Columns 0 and 1 of the rotation are negated (RDF -> LUF), the 4x4 inverted, ``R_new = w2c[:3,:3]^T``
    (row-major for PyTorch3D), ``T_new = w2c[:3, 3]``. focals (B, 2) and pps (B, 2) in screen pixels; with
    ``in_ndc`` they are expressed in NDC units: ``f / s`` and ``-(pp - (W, H)/2) / s``, s = min(H, W) / 2.
    """
    R, T = c2ws[:, :3, :3], c2ws[:, :3, 3:]
    R = torch.stack([-R[:, :, 0], -R[:, :, 1], R[:, :, 2]], 2)
    new_c2w = torch.cat([R, T], 2)
    bottom = torch.tensor([[[0.0, 0.0, 0.0, 1.0]]], dtype=c2ws.dtype).expand(c2ws.shape[0], 1, 4)
    w2c = torch.linalg.inv(torch.cat((new_c2w, bottom), 1))
    R_new, T_new = w2c[:, :3, :3].permute(0, 2, 1), w2c[:, :3, 3]
    focal, pp = focals, pps
    if in_ndc:
        s = min(height, width) / 2.0
        focal = focals / s
        pp = -(pps - torch.tensor([width / 2.0, height / 2.0], dtype=pps.dtype)) / s
    return SimpleNamespace(
        R=R_new,
        T=T_new,
        focal_length=focal,
        principal_point=pp,
        image_size=torch.tensor([[height, width]] * c2ws.shape[0]),
        in_ndc=lambda: in_ndc,
        _screen=(focals, pps),
    )


def pytorch3d_pixels(
    cams: SimpleNamespace, index: int, points: torch.Tensor, height: int, width: int
) -> torch.Tensor:
    """PyTorch3D semantics: X_view = X_world @ R + T (LUF view axes); NDC x = f_ndc X / Z + p_ndc with NDC +X left and
    +Y up; screen = (W/2, H/2) - s * ndc. Returns (N, 2) continuous pixel coordinates."""
    s = min(height, width) / 2.0
    X = points.double() @ cams.R[index].double() + cams.T[index].double()
    focal, pp = cams.focal_length[index].double(), cams.principal_point[index].double()
    if not cams.in_ndc():
        focal = focal / s
        pp = -(pp - torch.tensor([width / 2.0, height / 2.0], dtype=torch.float64)) / s
    ndc = focal * X[:, :2] / X[:, 2:3] + pp
    return torch.tensor([width / 2.0, height / 2.0], dtype=torch.float64) - s * ndc


def nerfstudio_cameras(
    c2w_gl: torch.Tensor, fx: float, fy: float, cx: float, cy: float, height: int, width: int
) -> SimpleNamespace:
    n = c2w_gl.shape[0]
    col = lambda v: torch.full((n, 1), float(v))
    return SimpleNamespace(
        camera_to_worlds=c2w_gl[:, :3, :4],
        fx=col(fx),
        fy=col(fy),
        cx=col(cx),
        cy=col(cy),
        width=col(width).long(),
        height=col(height).long(),
    )


def nerfstudio_pixels(cams: SimpleNamespace, index: int, points: torch.Tensor) -> torch.Tensor:
    """OpenGL camera (x right, y up, looking down -z): u = cx + fx x / -z, v = cy - fy y / -z."""
    c2w = cams.camera_to_worlds[index].double()
    local = (points.double() - c2w[:3, 3]) @ c2w[:3, :3]
    depth = -local[:, 2]
    u = cams.cx[index].double() + cams.fx[index].double() * local[:, 0] / depth
    v = cams.cy[index].double() - cams.fy[index].double() * local[:, 1] / depth
    return torch.stack([u, v], dim=1)
