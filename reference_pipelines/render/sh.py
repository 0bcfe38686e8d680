"""Real spherical harmonics up to degree 3 with gsplat's constants, sign convention and view direction.

Convention:
    - The view direction of Gaussian i in camera c is ``means[i] - campos[c]`` (from the camera centre to the
      Gaussian), normalised; ``campos = inverse(viewmat)[:3, 3]``.
    - Coefficient k multiplies basis k in gsplat's order (degree-major; within a degree the order y, z, x for
      degree 1, Sloan's "Efficient Spherical Harmonic Evaluation" layout, the same as graphdeco 3DGS).
    - The rendered colour is ``clamp_min(SH(dir) + 0.5, 0)``: a DC coefficient ``(rgb - 0.5) / C0`` gives ``rgb``.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["SH_C0", "eval_sh_bases", "num_sh_bases", "rgb_to_sh", "sh_to_color"]

SH_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, 0.31539156525252005, 0.5462742152960396)
_C3 = (0.5900435899266435, 2.890611442640554, 0.4570457994644658, 0.3731763325901154, 1.445305721320277)


def num_sh_bases(degree: int) -> int:
    """The number of SH coefficients of a degree: ``(degree + 1) ** 2``."""
    return (degree + 1) ** 2


def eval_sh_bases(degree: int, dirs: Tensor) -> Tensor:
    """Evaluate the real SH basis functions of degree 0..3 at unit directions.

    Args:
        degree: 0, 1, 2 or 3.
        dirs: (..., 3) unit directions (x, y, z).

    Returns:
        (..., (degree + 1) ** 2) basis values, differentiable in ``dirs``.
    """
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-_C1 * y, _C1 * z, -_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            _C2[0] * x * y,
            -_C2[0] * y * z,
            _C2[1] * (3.0 * zz - 1.0),
            -_C2[0] * x * z,
            _C2[2] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            -_C3[0] * y * (3.0 * xx - yy),
            _C3[1] * x * y * z,
            -_C3[2] * y * (5.0 * zz - 1.0),
            _C3[3] * z * (5.0 * zz - 3.0),
            -_C3[2] * x * (5.0 * zz - 1.0),
            _C3[4] * z * (xx - yy),
            -_C3[0] * x * (xx - 3.0 * yy),
        ]
    return torch.stack(out, dim=-1)


def sh_to_color(degree: int, dirs: Tensor, coeffs: Tensor) -> Tensor:
    """The view-dependent colour ``clamp_min(sum_k coeffs[..., k, :] * Y_k(dir) + 0.5, 0)``.

    Args:
        degree: SH degree 0..3 to evaluate; coefficients beyond ``(degree + 1) ** 2`` are ignored.
        dirs: (..., 3) view directions (need not be unit length; normalised here).
        coeffs: (..., K, 3) coefficients with K >= (degree + 1) ** 2, broadcastable against ``dirs``.

    Returns:
        (..., 3) colours, >= 0.
    """
    n = num_sh_bases(degree)
    unit = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    bases = eval_sh_bases(degree, unit)  # (..., n)
    rgb = (bases[..., None] * coeffs[..., :n, :]).sum(dim=-2)
    return torch.clamp_min(rgb + 0.5, 0.0)


def rgb_to_sh(rgb: Tensor) -> Tensor:
    """The DC coefficient that renders as ``rgb`` (inverse of degree-0 :func:`sh_to_color` for rgb >= 0)."""
    return (rgb - 0.5) / SH_C0
