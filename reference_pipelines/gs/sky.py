"""A sky at infinity: one colour per viewing direction, composited behind the Gaussians (opt-in, ``loop.sky``).

Without it, whatever no surface covers (an outdoor scene's sky) must be painted by Gaussians at a finite depth, a
few metres from the cameras: their depth is wrong by construction, every depth-aware loss (V2G's included) moves them,
and moved off their place they veil the test views. With it, a pixel's colour is
``rgb = sum_i w_i c_i + (1 - alpha) * sky(d)``, where ``d`` is the pixel's unit viewing ray in world coordinates: the
sky depends on the direction only, as a point at infinity does (no parallax), and the Gaussians are free to leave it.

Convention:
    - The map is equirectangular over the upper hemisphere, ``(3, h, w)``, in a frame whose third axis is ``up``
      (the training cameras' mean up, :func:`sky_basis`): row 0 looks straight up, row ``h - 1`` ends at the
      horizon, column ``k`` covers the azimuths ``[-pi + 2 pi k / w, -pi + 2 pi (k + 1) / w)`` with
      ``azimuth = atan2(d . e2, d . e1)``.
    - Texel centres carry their values exactly; between them the colour is bilinear, wrapping around in azimuth
      (no seam at +-pi), clamped at the zenith and down to the horizon.
    - Below the horizon the colour is the fixed ``below`` colour (the render background): what lies there in a
      capture is ground, at a finite depth, and a learnable map would paint it at infinity.
    - Ray directions go through pixel centres ``(j + 0.5, i + 0.5)`` (:func:`v2g.flow.pixel_grid`), OpenCV axes.

Why the upper hemisphere only (measured, docs/pipeline.md): a map of the whole sphere also learned the near ground
at the bottom of the training views where no Gaussian covered it yet, and showed it, at the wrong place, in the test
views. The default 8 x 64 map (texels of 11.25 x 5.6 degrees) is coarse on purpose: a sparse-view test camera looks
at directions no training view saw, and bilinear interpolation of a coarse map extends the sky there, where a fine
map would show its initial colour. Detail finer than that (clouds' edges) is left to the Gaussians.

How the map starts (measured, docs/pipeline.md): the texels that the training views' rays reach start at grey 0.5
(the middle of the colour range, :meth:`SkyMap.start_where_seen`), every other texel at the ``below`` colour (the
render background). A texel that no training ray reaches keeps its start, so a test view that looks there shows what
the pipeline without the sky shows in an empty pixel: a grey start everywhere put grey over the object-centric
orbit's black background (1.8 dB of test PSNR), a background start everywhere cost the forward-facing scene 0.3 dB
(outside its sky; not traced).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from v2g.errors import ConfigError
from v2g.flow import homogeneous_grid

__all__ = ["SkyMap", "ray_directions", "sample_sky", "sky_basis"]


def sky_basis(up: Tensor) -> Tensor:
    """(3, 3) rows ``e1, e2, up``: a right-handed orthonormal frame whose third axis is ``up`` (normalised).

    Raises:
        ConfigError: ``up`` is not a finite, non-zero 3-vector.
    """
    up = torch.as_tensor(up, dtype=torch.float64)
    if up.shape != (3,) or not bool(torch.isfinite(up).all()) or float(up.norm()) < 1e-9:
        raise ConfigError(
            f"sky_basis: expected up as a finite non-zero 3-vector, got {up.tolist()}.",
            expected="(3,) finite, non-zero",
            actual=up.tolist(),
        )
    up = up / up.norm()
    # the world axis least aligned with up seeds e1, so the frame never degenerates
    seed = torch.zeros(3, dtype=torch.float64)
    seed[int(torch.argmin(up.abs()))] = 1.0
    e1 = seed - (seed @ up) * up
    e1 = e1 / e1.norm()
    e2 = torch.linalg.cross(up, e1)
    return torch.stack([e1, e2, up])


def ray_directions(K: Tensor, w2c: Tensor, width: int, height: int) -> Tensor:
    """Unit world-space viewing rays through the pixel centres.

    Args:
        K: (C, 3, 3) intrinsics in pixels.
        w2c: (C, 4, 4) world-to-camera, OpenCV axes (x right, y down, z forward).
        width: W in pixels.
        height: H in pixels.

    Returns:
        (C, H, W, 3) unit directions ``R^T K^-1 [u, v, 1]``, normalised, in ``K``'s dtype and device.
    """
    grid = homogeneous_grid(height, width, device=K.device, dtype=K.dtype)  # (1, 3, H*W)
    cam = torch.linalg.solve(K, grid.expand(K.shape[0], -1, -1))  # (C, 3, H*W)
    world = w2c[:, :3, :3].transpose(1, 2) @ cam
    return F.normalize(world, dim=1).transpose(1, 2).reshape(K.shape[0], height, width, 3)


def sample_sky(texture: Tensor, basis: Tensor, directions: Tensor, below: Tensor) -> Tensor:
    """The sky's colour along world directions (differentiable in ``texture``).

    Args:
        texture: (3, h, w) equirectangular colours of the upper hemisphere (module docstring for the layout).
        basis: (3, 3) rows ``e1, e2, up`` (:func:`sky_basis`).
        directions: (C, H, W, 3) unit world directions.
        below: (3,) the colour below the horizon.

    Returns:
        (C, 3, H, W) colours.
    """
    local = directions @ basis.to(directions).T
    elevation = torch.asin(local[..., 2].clamp(-1.0, 1.0))
    azimuth = torch.atan2(local[..., 1], local[..., 0])
    h, w = texture.shape[-2:]
    # one wrapped column on each side: bilinear reads across +-pi come from the far edge, not from a clamp
    padded = torch.cat([texture[:, :, -1:], texture, texture[:, :, :1]], dim=2)[None]
    col = (
        1.0 + (azimuth + math.pi) / (2.0 * math.pi) * w
    )  # continuous column of the padded map (texel k+1: k+1.5)
    row = (1.0 - elevation / (0.5 * math.pi)) * h
    grid = torch.stack([2.0 * col / (w + 2) - 1.0, 2.0 * row / h - 1.0], dim=-1)
    c = directions.shape[0]
    above = F.grid_sample(
        padded.expand(c, -1, -1, -1).to(directions.dtype),
        grid,
        mode="bilinear",
        padding_mode="border",
        align_corners=False,
    )
    return torch.where((elevation >= 0.0)[:, None], above, below.to(above).view(1, 3, 1, 1))


class SkyMap(nn.Module):
    """The learnable sky at infinity: an equirectangular colour map of the upper hemisphere in the frame of ``up``.

    Args:
        up: (3,) the world's up direction (the training cameras' mean up).
        height: the map's rows (elevation, zenith to horizon).
        width: the map's columns (azimuth).
        init: the initial colour of every texel; None: ``below`` (:meth:`start_where_seen` then starts the texels
            the training views see at grey; module docstring).
        below: (3,) the fixed colour below the horizon (the render background; None: black).

    Raises:
        ConfigError: ``up`` is degenerate or the size is below 2 x 2.
    """

    def __init__(
        self,
        up: Tensor,
        height: int = 8,
        width: int = 64,
        init: float | None = None,
        below: Tensor | None = None,
    ) -> None:
        super().__init__()
        if int(height) < 2 or int(width) < 2:
            raise ConfigError(
                f"SkyMap: expected a map of at least 2 x 2 texels, got {height} x {width}; set loop.sky_size.",
                expected=">= 2 x 2",
                actual=(height, width),
            )
        self.register_buffer("basis", sky_basis(up).float())
        self.register_buffer(
            "below", torch.zeros(3) if below is None else torch.as_tensor(below).float().reshape(3)
        )
        start = self.below if init is None else torch.full((3,), float(init))
        self.texture = nn.Parameter(start.view(3, 1, 1).repeat(1, int(height), int(width)))

    def forward(self, K: Tensor, w2c: Tensor, width: int, height: int) -> Tensor:
        """(C, 3, H, W) the sky behind C cameras (``K`` (C, 3, 3), ``w2c`` (C, 4, 4), pixel-centre rays)."""
        dirs = ray_directions(K.to(self.texture), w2c.to(self.texture), int(width), int(height))
        return sample_sky(self.texture, self.basis, dirs, self.below)

    def seen_texels(self, K: Tensor, w2c: Tensor, width: int, height: int) -> Tensor:
        """(h, w) bool: the texels whose colour reaches some pixel of these cameras (a non-zero bilinear weight).

        Args:
            K: (C, 3, 3) intrinsics in pixels; w2c: (C, 4, 4) world-to-camera, OpenCV axes; width, height: pixels.
        """
        probe = torch.zeros_like(self.texture[:1], requires_grad=True)
        with torch.enable_grad():
            dirs = ray_directions(K.to(probe), w2c.to(probe), int(width), int(height))
            weight = sample_sky(probe.expand(3, -1, -1), self.basis, dirs, self.below)
            (grad,) = torch.autograd.grad(weight.sum(), probe)
        return grad[0] != 0

    @torch.no_grad()
    def start_where_seen(self, K: Tensor, w2c: Tensor, width: int, height: int, colour: float = 0.5) -> None:
        """Set the texels the training cameras see to ``colour`` (grey), leaving the others at their start.

        Args:
            K: (C, 3, 3) the training views' intrinsics; w2c: (C, 4, 4) world-to-camera; width, height: pixels.
            colour: the start of the seen texels.
        """
        seen = self.seen_texels(K, w2c, width, height)
        self.texture[:, seen] = float(colour)
