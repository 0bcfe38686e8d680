"""The step-time trust gates of V2G: photometric arbitration, occlusion-boundary band and a measured reliability.

:func:`trust_gates` turns the cached teacher weight ``M^T C^gamma`` of one drawn pair into the weight the loss uses,
and measures the teacher's reliability for this step:

    ``W = M^T C^gamma * (1 - F) * A * (1 - E)``,   ``R = sum(W M^G) / sum(M^T C^gamma M^G)``

with ``F`` the infinity mask (:mod:`v2g.parallax`: the teacher puts the pixel at infinity, which no finite depth can
follow), ``A`` the arbitration weight (:func:`v2g.arbitration.arbitration_weight`: the teacher explains the restored
target frame better than the current geometry, by a margin) and ``E`` the depth-edge band of the rendered source
depth and of the rendered target depth at the teacher's landing point (:func:`v2g.edges.depth_edge_band`). ``R`` is
the share of the teacher's confident, geometrically valid mass that survives the gates. Scaling the term by ``R``
makes its gradient per trusted pixel the same as if the loss were normalised by the whole confident mask: the term
fades in proportion to the evidence that the teacher knows more than the Gaussians, and the 0.9 x base-loss cap
remains the safety net. Everything here is detached: the gates select pixels, they carry no gradient.
"""

from __future__ import annotations

import torch

from v2g.arbitration import arbitration_weight, photometric_residual
from v2g.edges import depth_edge_band, edge_band_at

__all__ = ["TRUST_INFO_KEYS", "geometry_landing", "trust_gates"]

TRUST_INFO_KEYS = (
    "reliability",
    "teacher_coverage",
    "geometry_coverage",
    "edge_coverage",
    "arbitration_coverage",
    "infinity_coverage",
    "residual_teacher",
    "residual_geometry",
)
"""The trust gates' keys in a step's ``info`` (besides ``effective_weight``), in the order the regularizer packs them."""


def geometry_landing(
    depth_src: torch.Tensor,
    rays: torch.Tensor,
    offset: torch.Tensor,
    dst_size: tuple[int, int],
    *,
    min_depth: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Detached landing points ``p + F^G(p)`` (B, 2, H, W) of the current geometry and their validity (B, 1, H, W)
    (finite positive depth, in front of the target camera, inside it; occlusion is not tested here).

    ``rays``/``offset`` are :func:`v2g.flow.pair_rays`'s ``q`` and ``b``: a pixel with depth d lands at ``d q + b``.
    """
    with torch.no_grad():
        d = depth_src.detach()
        ok = torch.isfinite(d) & (d > 0)
        proj = torch.where(ok, d, torch.ones_like(d)) * rays + offset
        z = proj[:, 2:3]
        ok &= z > min_depth
        uv = proj[:, :2] / torch.where(ok, z, torch.ones_like(z))
        height, width = dst_size
        ok &= (uv[:, :1] >= 0) & (uv[:, :1] < width) & (uv[:, 1:] >= 0) & (uv[:, 1:] < height)
    return uv, ok


def trust_gates(
    teacher_weight: torch.Tensor,
    teacher_landing: torch.Tensor,
    geometry_landing_uv: torch.Tensor,
    geometry_ok: torch.Tensor,
    *,
    frame_src: torch.Tensor | None = None,
    frame_dst: torch.Tensor | None = None,
    depth_src: torch.Tensor | None = None,
    depth_dst: torch.Tensor | None = None,
    arbitration_margin: float | None = 0.01,
    arbitration_window: int = 3,
    arbitration_relative_margin: float | None = None,
    edge_rtol: float | None = 0.1,
    edge_radius: int = 1,
    far: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The gated teacher weight and what each gate did, as device tensors (nothing is read back to the host).

    Args:
        teacher_weight: (1, 1, H, W) cached ``M^T C^gamma`` (0 = invalid).
        teacher_landing: (1, 2, H, W) teacher landing points ``p + F^T`` in target pixels.
        geometry_landing_uv: (1, 2, H, W) current geometry's landing points (:func:`geometry_landing`).
        geometry_ok: (1, 1, H, W) bool validity of those.
        frame_src: (1, 3, H, W) restored source frame in [0, 1] (needed for arbitration).
        frame_dst: (1, 3, H', W') restored target frame in [0, 1] (needed for arbitration).
        depth_src: (1, 1, H, W) rendered source depth (for the edge band; detached).
        depth_dst: (1, 1, H', W') rendered target depth (for the edge band at the landing point; detached).
        arbitration_margin: margin of the arbitration in intensity units (None: no arbitration).
        arbitration_window: box size of the residuals.
        arbitration_relative_margin: the teacher must also win by this fraction of the geometry's residual
            (:func:`v2g.arbitration.arbitration_weight`; None: absolute margin only).
        edge_rtol: relative depth jump of an edge (None: no edge band).
        edge_radius: band half-width in pixels.
        far: (1, 1, H, W) bool infinity mask of the source frame (None: no infinity rule). Its pixels count in the
            base mass (the teacher is confident there) and are then removed, so ``R`` falls with them and no other
            pixel's gradient grows.

    Returns:
        weight: (1, 1, H, W) gated weight (detached).
        record: 0-dim tensors ``base_mass`` (confident, valid teacher mass) and ``kept_mass`` (what survives the
            gates; ``R = kept / base``), ``teacher_coverage``, ``geometry_coverage``, ``edge_coverage`` (fractions
            of the image), ``arbitration_coverage`` (fraction of the confident, valid pixels the teacher wins) and
            ``residual_teacher`` / ``residual_geometry`` (mean residuals there), ``infinity_coverage`` (fraction of
            the confident, valid pixels the infinity mask removes); NaN where a gate is off or nothing is confident.
    """
    with torch.no_grad():
        weight = teacher_weight.detach()
        ok = geometry_ok.to(weight.dtype)
        confident = (weight > 0).to(weight.dtype) * ok
        n_conf = confident.sum()
        nan = torch.full((), float("nan"), dtype=weight.dtype, device=weight.device)
        record = {
            "base_mass": (weight * ok).sum(),
            "teacher_coverage": (weight > 0).to(weight.dtype).mean(),
            "geometry_coverage": ok.mean(),
            "edge_coverage": nan,
            "arbitration_coverage": nan,
            "infinity_coverage": nan,
            "residual_teacher": nan,
            "residual_geometry": nan,
        }
        if far is not None:
            record["infinity_coverage"] = torch.where(
                n_conf > 0, (far.to(weight.dtype) * confident).sum() / n_conf.clamp_min(1.0), nan
            )
            weight = torch.where(far, torch.zeros_like(weight), weight)
        if edge_rtol is not None and (depth_src is not None or depth_dst is not None):
            band = torch.zeros_like(geometry_ok)
            if depth_src is not None:
                band |= depth_edge_band(depth_src, rtol=edge_rtol, radius=edge_radius)
            if depth_dst is not None:
                band |= edge_band_at(
                    depth_edge_band(depth_dst, rtol=edge_rtol, radius=edge_radius), teacher_landing
                )
            record["edge_coverage"] = band.to(weight.dtype).mean()
            weight = torch.where(band, torch.zeros_like(weight), weight)
        if arbitration_margin is not None and frame_src is not None and frame_dst is not None:
            src, dst = frame_src.to(weight.dtype), frame_dst.to(weight.dtype)
            r_t, in_t = photometric_residual(
                src, dst, teacher_landing.to(weight.dtype), window=arbitration_window
            )
            r_g, _ = photometric_residual(
                src, dst, geometry_landing_uv.to(weight.dtype), window=arbitration_window
            )
            trust = arbitration_weight(
                r_t, r_g, margin=arbitration_margin, relative_margin=arbitration_relative_margin
            )
            trust = torch.where(in_t & geometry_ok, trust, torch.zeros_like(trust))
            denom = n_conf.clamp_min(1.0)
            defined = n_conf > 0
            record["arbitration_coverage"] = torch.where(
                defined, ((trust > 0) * confident).sum() / denom, nan
            )
            record["residual_teacher"] = torch.where(defined, (r_t * confident).sum() / denom, nan)
            record["residual_geometry"] = torch.where(defined, (r_g * confident).sum() / denom, nan)
            weight = weight * trust
        record["kept_mass"] = (weight * ok).sum()
    return weight, record
