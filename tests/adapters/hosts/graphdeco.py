"""graphdeco-style camera doubles, built from the field semantics of shared/design/hosts.md (sections 2.2, 6, 8.2).

Nothing here comes from host code. The formulas are the documented ones:
- ``R`` is the camera-to-world rotation (the w2c rotation transposed), ``T`` the w2c translation;
  ``getWorld2View2(R, T, trans, scale)`` is the w2c of the camera in the world translated by ``trans`` and scaled by
  ``scale`` (about the origin); ``world_view_transform`` is its transpose;
- ``getProjectionMatrix``: frustum window l, r, b, t at ``znear``; ``P[0,0] = 2n/(r-l)``, ``P[1,1] = 2n/(t-b)``,
  ``P[0,2] = (r+l)/(r-l)``, ``P[1,2] = (t+b)/(t-b)``, ``P[2,2] = f/(f-n)``, ``P[2,3] = -f n/(f-n)``, ``P[3,2] = 1``
  (z forward, y down, depth to [0, 1]); centred: ``r = -l = n tan(FoVx/2)``, ``t = -b = n tan(FoVy/2)``;
- the shifted projection (GenFusion/GSFixer) moves the window so that the rasterizer puts the principal point at
  (cx, cy): ``r = n cx / fx``, ``l = n (cx - W) / fx`` (and likewise for y) in the same formula;
- ``full_proj_transform = world_view_transform @ projection_matrix.T``: clip = [x, y, z, 1] @ full_proj_transform;
- the rasterizer maps NDC to pixel index ``((v + 1) S - 1) / 2`` (ndc2Pix): continuous coordinate index + 0.5.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def get_world_to_view2(
    R: np.ndarray, t: np.ndarray, translate: np.ndarray | None = None, scale: float = 1.0
) -> np.ndarray:
    """w2c (4, 4) of the camera (R = c2w rotation, t = w2c translation) in the world moved by translate, scaled."""
    translate = np.zeros(3) if translate is None else np.asarray(translate, dtype=np.float64)
    Rt = np.eye(4)
    Rt[:3, :3] = R.T
    Rt[:3, 3] = t
    c2w = np.linalg.inv(Rt)
    c2w[:3, 3] = (c2w[:3, 3] + translate) * scale
    return np.linalg.inv(c2w)


def projection_matrix(
    znear: float, zfar: float, left: float, right: float, bottom: float, top: float
) -> np.ndarray:
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * znear / (right - left)
    P[1, 1] = 2.0 * znear / (top - bottom)
    P[0, 2] = (right + left) / (right - left)
    P[1, 2] = (top + bottom) / (top - bottom)
    P[3, 2] = 1.0
    P[2, 2] = zfar / (zfar - znear)
    P[2, 3] = -(zfar * znear) / (zfar - znear)
    return P


def get_projection_matrix(znear: float, zfar: float, fov_x: float, fov_y: float) -> np.ndarray:
    top, right = math.tan(fov_y / 2) * znear, math.tan(fov_x / 2) * znear
    return projection_matrix(znear, zfar, -right, right, -top, top)


def get_projection_matrix_shift(
    znear: float, zfar: float, fx: float, fy: float, cx: float, cy: float, width: int, height: int
) -> np.ndarray:
    return projection_matrix(
        znear, zfar, znear * (cx - width) / fx, znear * cx / fx, znear * (cy - height) / fy, znear * cy / fy
    )


class GraphdecoCamera:
    """A graphdeco ``Camera``/``SampleCamera``: the fields render() reads, built by the formulas above."""

    def __init__(
        self,
        R: np.ndarray,
        T: np.ndarray,
        FoVx: float,
        FoVy: float,
        width: int,
        height: int,
        *,
        cxcy: tuple[float, float] | None = None,
        trans: np.ndarray | None = None,
        scale: float = 1.0,
        znear: float = 0.01,
        zfar: float = 100.0,
        device: str = "cpu",
    ) -> None:
        self.R, self.T, self.FoVx, self.FoVy = R, T, FoVx, FoVy
        self.image_width, self.image_height, self.znear, self.zfar = width, height, znear, zfar
        self.world_view_transform = (
            torch.tensor(get_world_to_view2(R, T, trans, scale), dtype=torch.float32)
            .transpose(0, 1)
            .to(device)
        )
        if cxcy is None:
            proj = get_projection_matrix(znear, zfar, FoVx, FoVy)
        else:
            fx, fy = width / (2 * math.tan(FoVx / 2)), height / (2 * math.tan(FoVy / 2))
            proj = get_projection_matrix_shift(znear, zfar, fx, fy, cxcy[0], cxcy[1], width, height)
        self.projection_matrix = torch.tensor(proj, dtype=torch.float32).transpose(0, 1).to(device)
        self.full_proj_transform = (
            self.world_view_transform.unsqueeze(0).bmm(self.projection_matrix.unsqueeze(0))
        ).squeeze(0)
        self.camera_center = self.world_view_transform.inverse()[3, :3]


def camera_from_w2c_K(
    w2c: np.ndarray, K: np.ndarray, width: int, height: int, **kwargs: object
) -> GraphdecoCamera:
    """SampleCamera(CameraInfo) semantics: R = w2c[:3,:3].T, T = w2c[:3,3], FoV from the focal, shifted projection."""
    fov_x = 2 * math.atan(width / (2 * K[0, 0]))
    fov_y = 2 * math.atan(height / (2 * K[1, 1]))
    return GraphdecoCamera(
        w2c[:3, :3].T,
        w2c[:3, 3],
        fov_x,
        fov_y,
        width,
        height,
        cxcy=(float(K[0, 2]), float(K[1, 2])),
        **kwargs,
    )


def rasterizer_pixels(camera: object, points: torch.Tensor) -> torch.Tensor:
    """(N, 2) continuous pixel coordinates of world points as graphdeco's rasterizer places them (float64)."""
    fpt = torch.as_tensor(camera.full_proj_transform).double().cpu()
    hom = torch.cat([points.double(), torch.ones(points.shape[0], 1, dtype=torch.float64)], dim=1) @ fpt
    ndc = hom[:, :3] / hom[:, 3:4]
    size = torch.tensor([camera.image_width, camera.image_height], dtype=torch.float64)
    index = ((ndc[:, :2] + 1.0) * size - 1.0) / 2.0
    return index + 0.5


def rasterizer_K_and_w2c(camera: object) -> tuple[torch.Tensor, torch.Tensor]:
    """The pinhole (K, w2c) the rasterizer effectively uses, found by probing its projection (no converter code)."""
    w2c = torch.as_tensor(camera.world_view_transform).double().cpu().T
    c2w = torch.linalg.inv(w2c)
    probe_cam = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]], dtype=torch.float64)
    probe_world = probe_cam @ c2w[:3, :3].T + c2w[:3, 3]
    uv = rasterizer_pixels(camera, probe_world)
    K = torch.tensor(
        [[uv[1, 0] - uv[0, 0], 0.0, uv[0, 0]], [0.0, uv[2, 1] - uv[0, 1], uv[0, 1]], [0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )
    return K, w2c
