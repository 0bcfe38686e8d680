"""EWA projection of 3D Gaussians to screen space with gsplat's constants (pinhole cameras).

Everything here is plain differentiable PyTorch over all (camera, Gaussian) pairs; the rasterizer consumes the result.

Convention:
    - ``viewmats`` (C, 4, 4) world-to-camera, OpenCV axes; ``Ks`` (C, 3, 3) in pixels, pixel centres at j + 0.5.
    - The 2D covariance is ``J W Sigma W^T J^T + eps2d * I`` (eps2d = 0.3 px^2, gsplat's "classic" low-pass, no
      opacity compensation), with the Jacobian J evaluated at the camera-space mean whose x/z and y/z are clamped to
      1.3 times the half field of view (gsplat / graphdeco), while the projected centre itself is not clamped.
    - The screen radius follows gsplat 1.5's opacity-aware box: per axis ``ceil(extend * sqrt(cov2d_aa))`` with
      ``extend = min(3.33, sqrt(2 ln(opacity / (1/255))))``; a Gaussian is culled (radius 0) when its camera z is
      outside (near_plane, far_plane), its opacity is below 1/255, its 2D determinant is not positive, or its box
      misses the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "ALPHA_THRESHOLD",
    "EPS2D",
    "MAX_ALPHA",
    "MAX_EXTEND",
    "TRANSMITTANCE_MIN",
    "Projection",
    "project_gaussians",
    "quat_scale_to_covar",
    "quat_to_rotmat",
]

#: Pairs whose alpha is below this are skipped (gsplat ``ALPHA_THRESHOLD``).
ALPHA_THRESHOLD = 1.0 / 255.0
#: Alpha is clamped to this from above (gsplat ``min(0.999f, ...)``).
MAX_ALPHA = 0.999
#: Compositing of a pixel stops before the Gaussian that would bring the transmittance to <= this.
TRANSMITTANCE_MIN = 1e-4
#: Low-pass variance added to the 2D covariance, px^2.
EPS2D = 0.3
#: The screen-box extent in 2D standard deviations for opacity 1 (sqrt(2 ln 255) = 3.33).
MAX_EXTEND = 3.33


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices of (unnormalised) quaternions.

    Args:
        quats: (..., 4) quaternions w, x, y, z; normalised here.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*quats.shape[:-1], 3, 3)


def quat_scale_to_covar(quats: Tensor, scales: Tensor) -> Tensor:
    """World-space covariances ``R S S R^T``.

    Args:
        quats: (N, 4) quaternions w, x, y, z.
        scales: (N, 3) standard deviations along the local axes, world units.

    Returns:
        (N, 3, 3) symmetric covariances.
    """
    m = quat_to_rotmat(quats) * scales[:, None, :]
    return m @ m.transpose(-1, -2)


@dataclass
class Projection:
    """Screen-space Gaussians for C cameras and N Gaussians.

    Attributes:
        means2d: (C, N, 2) projected centres in pixels (differentiable).
        conics: (C, N, 3) upper triangle (a, b, c) of the inverse 2D covariance, so that the Gaussian's exponent at
            offset (dx, dy) is ``sigma = 0.5 (a dx^2 + c dy^2) + b dx dy`` (differentiable).
        depths: (C, N) camera z of the centres (differentiable).
        radii: (C, N, 2) int32 per-axis screen radii in pixels, 0 where culled.
        extend: (C, N) the opacity-aware extent in standard deviations used for the radii (no grad).
    """

    means2d: Tensor
    conics: Tensor
    depths: Tensor
    radii: Tensor
    extend: Tensor


def project_gaussians(
    means: Tensor,
    covars: Tensor,
    opacities: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = EPS2D,
) -> Projection:
    """Project world-space Gaussians into C pinhole cameras (EWA splatting, gsplat's pinhole path).

    Args:
        means: (N, 3) world-space centres.
        covars: (N, 3, 3) world-space covariances.
        opacities: (N,) opacities in [0, 1] (only for the opacity-aware radius; no gradient flows through it).
        viewmats: (C, 4, 4) world-to-camera, OpenCV axes.
        Ks: (C, 3, 3) intrinsics in pixels.
        width: image width in pixels.
        height: image height in pixels.
        near_plane: centres with camera z <= this are culled.
        far_plane: centres with camera z >= this are culled.
        eps2d: variance added to the 2D covariance's diagonal, px^2.

    Returns:
        A :class:`Projection`.
    """
    rot = viewmats[:, None, :3, :3]  # (C, 1, 3, 3)
    means_c = (rot @ means[None, :, :, None]).squeeze(-1) + viewmats[:, None, :3, 3]  # (C, N, 3)
    covars_c = rot @ covars[None] @ rot.transpose(-1, -2)  # (C, N, 3, 3)
    tx, ty, tz = means_c.unbind(-1)
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]

    # The Jacobian is evaluated at a centre clamped to 1.3x the half field of view, which keeps the footprint of
    # Gaussians far outside the frustum bounded (gsplat persp_proj); guard z against 0 for culled ones.
    tz_safe = torch.where(tz.abs() > 1e-12, tz, torch.full_like(tz, 1e-12))
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx
    lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy
    txc = tz_safe * torch.maximum(torch.minimum(tx / tz_safe, lim_x_pos), -lim_x_neg)
    tyc = tz_safe * torch.maximum(torch.minimum(ty / tz_safe, lim_y_pos), -lim_y_neg)
    zero = torch.zeros_like(tz)
    jac = torch.stack(
        [fx / tz_safe, zero, -fx * txc / tz_safe**2, zero, fy / tz_safe, -fy * tyc / tz_safe**2], dim=-1
    ).reshape(*tz.shape, 2, 3)
    cov2d = jac @ covars_c @ jac.transpose(-1, -2)  # (C, N, 2, 2)
    a = cov2d[..., 0, 0] + eps2d
    c = cov2d[..., 1, 1] + eps2d
    b = 0.5 * (cov2d[..., 0, 1] + cov2d[..., 1, 0])
    det = a * c - b * b
    det_safe = det.clamp_min(1e-10)
    conics = torch.stack([c / det_safe, -b / det_safe, a / det_safe], dim=-1)
    means2d = torch.stack([fx * tx / tz_safe + cx, fy * ty / tz_safe + cy], dim=-1)

    with torch.no_grad():
        ratio = (opacities.detach() / ALPHA_THRESHOLD).clamp_min(1.0)
        extend = torch.sqrt(2.0 * torch.log(ratio)).clamp_max(MAX_EXTEND)[None].expand_as(tz)
        radius_x = torch.ceil(extend * a.detach().clamp_min(0).sqrt())
        radius_y = torch.ceil(extend * c.detach().clamp_min(0).sqrt())
        m2 = means2d.detach()
        valid = (
            (det.detach() > 0)
            & (tz.detach() > near_plane)
            & (tz.detach() < far_plane)
            & (opacities.detach() >= ALPHA_THRESHOLD)[None]
            & (m2[..., 0] + radius_x > 0)
            & (m2[..., 0] - radius_x < width)
            & (m2[..., 1] + radius_y > 0)
            & (m2[..., 1] - radius_y < height)
            & torch.isfinite(m2).all(dim=-1)
        )
        radii = torch.stack([radius_x, radius_y], dim=-1) * valid[..., None]
        radii = radii.to(torch.int32)
    return Projection(means2d=means2d, conics=conics, depths=tz, radii=radii, extend=extend)
