"""Spherical harmonics: the basis against a hand evaluation from associated Legendre polynomials, and the colour and
view-direction conventions in a render."""

from __future__ import annotations

import math

import pytest
import torch
from v2g.reference_pipelines.render import make_renderer
from v2g.reference_pipelines.render.sh import SH_C0, eval_sh_bases, rgb_to_sh, sh_to_color


def _legendre(l: int, m: int, x: torch.Tensor) -> torch.Tensor:
    """Associated Legendre P_l^m(x), m >= 0, with the Condon-Shortley phase (-1)^m, written out for l <= 3."""
    s = torch.sqrt(1 - x * x)
    table = {
        (0, 0): lambda: torch.ones_like(x),
        (1, 0): lambda: x,
        (1, 1): lambda: -s,
        (2, 0): lambda: 0.5 * (3 * x * x - 1),
        (2, 1): lambda: -3 * x * s,
        (2, 2): lambda: 3 * s * s,
        (3, 0): lambda: 0.5 * (5 * x**3 - 3 * x),
        (3, 1): lambda: -1.5 * (5 * x * x - 1) * s,
        (3, 2): lambda: 15 * x * s * s,
        (3, 3): lambda: -15 * s**3,
    }
    return table[(l, m)]()


def _hand_sh(degree: int, dirs: torch.Tensor) -> torch.Tensor:
    """Real SH Y_lm in spherical angles (theta from +z, phi from +x), index l^2 + l + m."""
    theta = torch.acos(dirs[:, 2].clamp(-1, 1))
    phi = torch.atan2(dirs[:, 1], dirs[:, 0])
    out = []
    for l in range(degree + 1):
        for m in range(-l, l + 1):
            am = abs(m)
            k = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - am) / math.factorial(l + am))
            p = _legendre(l, am, torch.cos(theta))
            if m > 0:
                out.append(math.sqrt(2) * k * p * torch.cos(m * phi))
            elif m < 0:
                out.append(math.sqrt(2) * k * p * torch.sin(am * phi))
            else:
                out.append(k * p)
    return torch.stack(out, dim=-1)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_basis_matches_hand_evaluation(degree: int) -> None:
    dirs = torch.randn(200, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(degree))
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(eval_sh_bases(degree, dirs), _hand_sh(degree, dirs), atol=1e-12, rtol=0)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_colour_is_sh_plus_half_clamped(degree: int) -> None:
    g = torch.Generator().manual_seed(10 + degree)
    dirs = torch.randn(50, 3, dtype=torch.float64, generator=g) * 3.0  # not unit: normalised inside
    coeffs = torch.randn(50, 16, 3, dtype=torch.float64, generator=g)
    n = (degree + 1) ** 2
    unit = dirs / dirs.norm(dim=-1, keepdim=True)
    want = torch.clamp_min((_hand_sh(degree, unit)[:, :, None] * coeffs[:, :n]).sum(1) + 0.5, 0.0)
    torch.testing.assert_close(sh_to_color(degree, dirs, coeffs), want, atol=1e-12, rtol=0)
    assert (want == 0).any(), "the clamp must be exercised"


def test_rgb_to_sh_round_trip() -> None:
    rgb = torch.tensor([[0.0, 0.25, 1.0]], dtype=torch.float64)
    dc = rgb_to_sh(rgb)
    assert torch.allclose(dc, (rgb - 0.5) / SH_C0)
    torch.testing.assert_close(
        sh_to_color(0, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64), dc[:, None]), rgb
    )


def _single_gaussian_colour(camera_z: float, coeff_z: float) -> torch.Tensor:
    """Colour at the centre pixel of one opaque-ish Gaussian at the origin seen from (0, 0, camera_z)."""
    w = h = 9
    means = torch.zeros(1, 3, dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64)
    scales = torch.full((1, 3), 0.3, dtype=torch.float64)
    opac = torch.tensor([0.9], dtype=torch.float64)
    sh = torch.zeros(1, 4, 3, dtype=torch.float64)
    sh[0, 2] = coeff_z  # basis 2 = +C1 z
    w2c = torch.eye(4, dtype=torch.float64)
    if camera_z > 0:  # looking down -z: rotate 180 degrees about y
        w2c[0, 0], w2c[2, 2] = -1.0, -1.0
    w2c[2, 3] = abs(camera_z)
    ks = torch.tensor([[[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]]], dtype=torch.float64)
    out = make_renderer("cpu")(means, quats, scales, opac, sh, w2c[None], ks, w, h, sh_degree=1)
    return out.rgb[0, :, 4, 4] / out.alpha[0, 0, 4, 4]


def test_view_direction_points_from_camera_to_gaussian() -> None:
    c1 = 0.4886025119029199
    # Camera at z = -4 looking along +z: direction (0, 0, 1); camera at z = +4 looking along -z: (0, 0, -1).
    torch.testing.assert_close(
        _single_gaussian_colour(-4.0, 0.3), torch.full((3,), 0.5 + 0.3 * c1, dtype=torch.float64)
    )
    torch.testing.assert_close(
        _single_gaussian_colour(4.0, 0.3), torch.full((3,), 0.5 - 0.3 * c1, dtype=torch.float64)
    )
