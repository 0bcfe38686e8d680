"""The ``classical`` restorer: weights-free, geometry-guided propagation of the real endpoint references.

Design (g2v.md section 5.2; prior art: view interpolation, Chen & Williams 1993; Unstructured Lumigraph
Rendering, Buehler et al. 2001; forward-backward/occlusion validity, Sundaram et al. 2010; blind temporal
consistency, Bonneel et al. 2015):

1. **Correspondences.** Each pixel x of frame t is back-projected with the rendered depth ``D_t(x)`` and
   projected into every reference camera r: ``c = pi(K_r, T_r T_t^-1 D_t(x) K_t^-1 x~)``, landing at depth
   ``z``.
2. **Depth consistency.** ``g_t^r(x) = exp(-(|z - D_r(c)| / (tol * D_r(c)))^2)`` where ``D_r`` is the
   reference's depth (its rendered depth, or ``reference_depths`` when given); 0 outside the reference image
   or where either depth is missing. It is the occlusion test made soft.
3. **Propagation and frame-position blend.** ``P_t = sum_r w_t^r g_t^r I_r(c) / sum_r w_t^r g_t^r`` with
   ``w_t^r = max(1 - |t - t_r| / (T - 1), w_min)``: for the usual endpoint pair this is the paper's ``1 -
   tau_t`` / ``tau_t`` (``tau_t = t / (T - 1)``), floored so a far reference still fills what the near one
   cannot see.
4. **Render fallback.** ``O_t = (1 - a_t) R_t + a_t P_t`` with ``a_t = strength * max_r g_t^r``: where no
   reference sees the pixel consistently the render stays.
5. **Light temporal filtering.** A forward and a backward recursive pass ``y_t = (1 - beta v) x_t + beta v
   warp(y_{t-+1})`` (warped with the same depth reprojection, ``v`` its depth consistency), averaged. Frames
   that carry a reference are pinned to it exactly.

What it knows: only the references and the **current** rendered depth. Where that depth is wrong, the
references are pasted at the wrong places consistently with the wrong geometry, so V2G's teacher flow on its
output mostly agrees with the current geometry (motion follows ``D_t``): V2G then adds little. It is the
honest CPU default, not a substitute for a video model's knowledge.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import v2g
from v2g.errors import ConfigError

from ..data.cameras import as_cameras
from .protocol import ClipToRestore
from .warp import reproject, sample

__all__ = ["ClassicalRestorer"]


@dataclass
class ClassicalRestorer:
    """Geometry-guided endpoint propagation (see the module docstring).

    Args:
        depth_tol: relative depth tolerance of the consistency test (0.05 = 5 %).
        strength: scale of the blend towards the propagated references, in [0, 1] (0 = the renders).
        min_frame_weight: floor of the frame-position weight ``w_t^r``.
        temporal: the temporal filter's ``beta`` in [0, 1) (0 = off).
    """

    depth_tol: float = 0.05
    strength: float = 1.0
    min_frame_weight: float = 0.05
    temporal: float = 0.3
    name: str = "classical"

    def __post_init__(self) -> None:
        if not self.depth_tol > 0:
            raise ConfigError(f"ClassicalRestorer: expected depth_tol > 0, got {self.depth_tol}.")
        if not 0.0 <= self.strength <= 1.0:
            raise ConfigError(f"ClassicalRestorer: expected strength in [0, 1], got {self.strength}.")
        if not 0.0 <= self.temporal < 1.0:
            raise ConfigError(f"ClassicalRestorer: expected temporal in [0, 1), got {self.temporal}.")
        if not 0.0 < self.min_frame_weight <= 1.0:
            raise ConfigError(
                f"ClassicalRestorer: expected min_frame_weight in (0, 1], got {self.min_frame_weight}."
            )

    def _consistency(self, z: Tensor, d_ref: Tensor, ok: Tensor) -> Tensor:
        rel = (z - d_ref).abs() / (self.depth_tol * d_ref.clamp_min(1e-12))
        return torch.where(ok & (d_ref > 0), torch.exp(-rel.square()), torch.zeros_like(z))

    def _warp_from(
        self, src_img: Tensor, src_depth: Tensor, depth: Tensor, cams: v2g.Cameras, cams_src: v2g.Cameras
    ) -> tuple[Tensor, Tensor]:
        """Sample ``src_img`` (B, 3, H, W), seen by ``cams_src`` with depth ``src_depth``, into the frames of
        ``cams`` with ``depth``: values (B, 3, H, W) and depth consistency g (B, 1, H, W)."""
        uv, z, valid = reproject(depth, cams, cams_src)
        vals, inside = sample(src_img, uv)
        d_src, _ = sample(src_depth, uv)
        # Bilinear depth mixes surfaces at edges: also require every tap to be valid (min-pool of validity).
        has, _ = sample((src_depth > 0).to(src_depth.dtype), uv)
        g = self._consistency(z, d_src, valid & inside & (has > 0.999))
        return vals, g

    def restore(self, clip: ClipToRestore) -> Tensor:
        """Restored frames (T, 3, H, W) in [0, 1]."""
        R, D = clip.frames, clip.depths
        T = clip.num_frames
        cams = as_cameras(clip.cameras, clip.height, clip.width).to(device=D.device, dtype=D.dtype)
        out = R.clone()
        if clip.references and self.strength > 0:
            num = torch.zeros_like(R)
            den = torch.zeros_like(D)
            a = torch.zeros_like(D)
            t = torch.arange(T, dtype=D.dtype, device=D.device)
            for r, ref in clip.references.items():
                d_ref = clip.reference_depths.get(r, D[r]).to(D.dtype)
                vals, g = self._warp_from(
                    ref.to(R.dtype).expand(T, -1, -1, -1),
                    d_ref.expand(T, -1, -1, -1),
                    D,
                    cams,
                    cams[[int(r)] * T],
                )
                w = (1 - (t - int(r)).abs() / max(T - 1, 1)).clamp_min(self.min_frame_weight).view(T, 1, 1, 1)
                num += w * g * vals
                den += w * g
                a = torch.maximum(a, g)
            P = num / den.clamp_min(1e-12)
            a = self.strength * a
            out = torch.where(den > 0, (1 - a) * R + a * P, R)
        if self.temporal > 0 and T > 1:
            out = self._temporal_filter(out, D, cams)
        for r, ref in clip.references.items():
            out[r] = ref.to(out.dtype)
        return out.clamp(0.0, 1.0)

    def _temporal_filter(self, x: Tensor, D: Tensor, cams: v2g.Cameras) -> Tensor:
        T = x.shape[0]
        passes = []
        for order in (range(1, T), range(T - 2, -1, -1)):
            y = x.clone()
            for t in order:
                p = t - 1 if order.step == 1 else t + 1
                vals, g = self._warp_from(y[p : p + 1], D[p : p + 1], D[t : t + 1], cams[t], cams[p])
                b = self.temporal * g
                y[t] = ((1 - b) * x[t : t + 1] + b * vals)[0]
            passes.append(y)
        return 0.5 * (passes[0] + passes[1])
