"""The CPU backend: our pure-PyTorch rasterizer behind the :class:`Renderer` protocol.

It follows gsplat's pinhole "classic" path step by step (projection constants in :mod:`.projection`, compositing
rules in :mod:`.rasterize`, SH in :mod:`.sh`), so the CUDA backend and this one render the same image up to float
rounding. It runs on any device (on CUDA it works but gsplat is far faster) and in float32 or float64 (float64 for
gradcheck).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .projection import project_gaussians, quat_scale_to_covar
from .protocol import RenderCall, RendererBase, RenderOutput
from .rasterize import build_tile_entries, composite
from .sh import sh_to_color

__all__ = ["CpuRenderer", "rasterize_cpu"]

#: Depth is reported only where the accumulated opacity reaches this (elsewhere 0).
DEPTH_ALPHA_MIN = 1e-6


def rasterize_cpu(call: RenderCall, tile_size: int = 4, chunk_elems: int = 1 << 22) -> RenderOutput:
    """Render a (validated) call with the pure-PyTorch rasterizer.

    Args:
        call: the arguments (shapes and conventions in :mod:`.protocol`).
        tile_size: tile edge in pixels (a speed knob; the image does not depend on it).
        chunk_elems: (entry, tile pixel) elements processed at once; bounds the temporaries.

    Returns:
        A :class:`RenderOutput`; ``means2d`` is the (C, N, 2) projection through which the image gradients flow.
    """
    k = call
    dtype = k.means.dtype
    viewmats, Ks, opacities = k.viewmats.to(dtype), k.Ks.to(dtype), k.opacities.to(dtype)
    width, height, c = k.width, k.height, k.n_cameras
    covars = quat_scale_to_covar(k.quats, k.scales)
    proj = project_gaussians(
        k.means, covars, opacities, viewmats, Ks, width, height, k.near_plane, k.far_plane
    )
    visible = (proj.radii > 0).all(dim=-1)  # (C, N)
    cam_v, gid_v = visible.nonzero(as_tuple=True)  # camera-major, Gaussian index ascending
    depth_v = proj.depths[cam_v, gid_v]
    # Order by (camera, depth), ties by Gaussian index (two stable sorts), like gsplat's sorted tile keys.
    order = torch.sort(depth_v.detach(), stable=True).indices
    order = order[torch.sort(cam_v[order], stable=True).indices]
    cam_v, gid_v, depth_v = cam_v[order], gid_v[order], depth_v[order]

    if k.sh_degree is None:
        rgb_v = k.colors[gid_v]
    else:
        campos = torch.linalg.inv(viewmats)[:, :3, 3]  # (C, 3) camera centres in world
        rgb_v = sh_to_color(k.sh_degree, k.means[gid_v] - campos[cam_v], k.colors[gid_v])
    means2d_v = proj.means2d[cam_v, gid_v]
    conics_v = proj.conics[cam_v, gid_v]
    params = torch.cat([means2d_v, conics_v, opacities[gid_v, None]], dim=1)  # (V, 6)
    # Composited features: RGB, camera z, and a constant 1 whose composite is the accumulated alpha.
    feats = torch.cat([rgb_v.to(dtype), depth_v[:, None], torch.ones_like(depth_v[:, None])], dim=1)  # (V, 5)
    entries = build_tile_entries(
        means2d_v.detach(), conics_v.detach(), opacities[gid_v].detach(), cam_v, width, height, tile_size,
    )  # fmt: skip
    acc = composite(params, feats, entries, c, width, height, chunk_elems)
    rgb, alpha = acc[:, :3], acc[:, 4:5]
    if k.backgrounds is not None:
        rgb = rgb + (1.0 - alpha) * k.backgrounds.to(dtype)[:, :, None, None]
    has = alpha >= DEPTH_ALPHA_MIN
    depth = torch.where(has, acc[:, 3:4] / alpha.clamp_min(DEPTH_ALPHA_MIN), torch.zeros_like(alpha))
    return RenderOutput(
        rgb=rgb,
        depth=depth,
        alpha=alpha,
        means2d=proj.means2d,
        radii=proj.radii.max(dim=-1).values,
        width=width,
        height=height,
    )


@dataclass
class CpuRenderer(RendererBase):
    """:class:`Renderer` backed by :func:`rasterize_cpu` (call it like any renderer; see ``Renderer.__call__``).

    Attributes:
        tile_size: tile edge in pixels (speed only).
        chunk_elems: elements per compositing chunk (memory only).
    """

    tile_size: int = 4
    chunk_elems: int = 1 << 22

    def render(self, call: RenderCall) -> RenderOutput:
        """Render a validated call."""
        return rasterize_cpu(call, self.tile_size, self.chunk_elems)
