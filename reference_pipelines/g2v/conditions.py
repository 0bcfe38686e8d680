"""The Flow-Geometry condition Q^F = [M^D, G^D, F_x, F_y] and endpoint correspondences (paper section 3.2,
appendix A).

- M^D, depth consistency: monocular depth is scale/shift aligned to the rendered depth (least squares, in
  disparity space when the provider predicts disparity, with one trimmed refit), then ``M = exp(-|D_a - D_r| /
  (lambda D_r))`` on pixels the render covers and 0 where it is empty.
- G^D, structure: the Sobel gradient magnitude of the per-frame normalised monocular depth, divided by its
  99th percentile and clipped to [0, 1].
- F_x, F_y: adjacent-frame flow ``F_t = teacher(I_t, I_{t+1})`` normalised FloVD-style, ``sign(f) sqrt(|f| /
  s)`` clipped to [-1, 1], with s proportional to the image size; the last frame (no successor) gets zero
  flow.
- Endpoint correspondences c^r(x) for the local reference branch: reprojection with the rendered depth and the
  cameras.

Convention:
    depth (T, 1, H, W) camera z (<= 0 = empty); flow (T, 2, H, W) px, channel 0 = +x; pixel j's centre at j +
    0.5.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from v2g._checks import check_map
from v2g.errors import ConfigError, ShapeError

__all__ = [
    "adjacent_flows",
    "align_scale_shift",
    "build_flow_geometry",
    "depth_consistency",
    "depth_gradient",
    "endpoint_correspondences",
    "latent_frame_indices",
    "normalize_flow",
    "to_token_grid",
]

FlowTeacher = Callable[[Tensor, Tensor], Tensor]


def align_scale_shift(pred: Tensor, target: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Least-squares ``(s, t)`` per frame minimising ``sum_mask (s pred + t - target)^2``.

    Args:
        pred: (T, 1, H, W) the quantity to align (monocular depth or disparity).
        target: (T, 1, H, W) what to align to.
        mask: (T, 1, H, W) bool, pixels that take part. Frames with fewer than 2 pixels or a constant ``pred``
            get ``s = 1`` and ``t = mean(target - pred)`` (0 when empty).

    Returns:
        scale (T,), shift (T,).
    """
    m = mask.to(pred.dtype).flatten(1)
    p, y = pred.flatten(1), target.flatten(1)
    p = torch.where(m > 0, p, torch.zeros_like(p))
    y = torch.where(m > 0, y, torch.zeros_like(y))
    n = m.sum(1)
    safe_n = n.clamp_min(1)
    mp, my = (p * m).sum(1) / safe_n, (y * m).sum(1) / safe_n
    var = (((p - mp[:, None]) ** 2) * m).sum(1)
    cov = ((p - mp[:, None]) * (y - my[:, None]) * m).sum(1)
    ok = (n >= 2) & (var > 1e-12 * safe_n)
    scale = torch.where(ok, cov / var.clamp_min(1e-30), torch.ones_like(var))
    shift = torch.where(ok, my - scale * mp, my - mp)
    return scale, shift


def depth_consistency(
    rendered_depth: Tensor,
    mono: Tensor,
    alphas: Tensor | None = None,
    *,
    mono_is_disparity: bool = True,
    rel_scale: float = 0.1,
    alpha_min: float = 0.5,
    trim_quantile: float = 0.8,
) -> Tensor:
    """M^D: agreement of scale/shift-aligned monocular depth with the rendered depth, in [0, 1].

    Args:
        rendered_depth: (T, 1, H, W) rendered camera z-depth, <= 0 where empty.
        mono: (T, 1, H, W) monocular prediction, relative disparity (``mono_is_disparity``) or relative depth.
        alphas: (T, 1, H, W) rendered opacity; pixels below ``alpha_min`` count as empty. None: all covered.
        mono_is_disparity: align ``s mono + t`` to ``1 / D_r`` (Depth-Anything outputs disparity) instead of
            to ``D_r``.
        rel_scale: lambda in ``exp(-|D_a - D_r| / (lambda D_r))``.
        alpha_min: opacity threshold of a covered pixel.
        trim_quantile: after a first fit, refit on the pixels whose relative error is below this quantile, so
            that artifact regions do not bias the alignment.

    Returns:
        (T, 1, H, W) M^D in [0, 1]; exactly 0 on empty pixels.

    Raises:
        ShapeError: shapes disagree.
        ConfigError: ``rel_scale <= 0`` or ``trim_quantile`` outside (0, 1].
    """
    func = "depth_consistency"
    check_map(func, "rendered_depth", rendered_depth, 1, batch="T")
    if mono.shape != rendered_depth.shape:
        raise ShapeError(
            f"{func}: expected mono of shape {tuple(rendered_depth.shape)}, got {tuple(mono.shape)}."
        )
    if alphas is not None and alphas.shape != rendered_depth.shape:
        raise ShapeError(
            f"{func}: expected alphas of shape {tuple(rendered_depth.shape)}, got {tuple(alphas.shape)}."
        )
    if rel_scale <= 0 or not 0 < trim_quantile <= 1:
        raise ConfigError(
            f"{func}: need rel_scale > 0 and trim_quantile in (0, 1], got {rel_scale}, {trim_quantile}."
        )
    d_r = rendered_depth
    valid = (d_r > 0) & torch.isfinite(d_r) & torch.isfinite(mono)
    if alphas is not None:
        valid = valid & (alphas >= alpha_min)
    safe_dr = torch.where(valid, d_r, torch.ones_like(d_r))
    target = 1.0 / safe_dr if mono_is_disparity else safe_dr

    def aligned(mask: Tensor) -> Tensor:
        s, t = align_scale_shift(mono, target, mask)
        a = s.view(-1, 1, 1, 1) * mono + t.view(-1, 1, 1, 1)
        if mono_is_disparity:
            # A non-positive aligned disparity means "infinitely far": give it a huge depth (error -> M = 0).
            return torch.where(a > 1e-8, 1.0 / a.clamp_min(1e-8), torch.full_like(a, 1e8))
        return a

    rel = (aligned(valid) - safe_dr).abs() / safe_dr
    if trim_quantile < 1:
        thr = torch.stack(
            [
                torch.quantile(r[v].float(), trim_quantile) if v.sum() > 1 else r.new_tensor(float("inf"))
                for r, v in zip(rel.flatten(1), valid.flatten(1))
            ]
        ).to(rel.dtype)
        rel = (aligned(valid & (rel <= thr.view(-1, 1, 1, 1))) - safe_dr).abs() / safe_dr
    return torch.where(valid, torch.exp(-rel / rel_scale), torch.zeros_like(rel))


def depth_gradient(mono: Tensor, *, low: float = 0.02, high: float = 0.98, eps: float = 1e-6) -> Tensor:
    """G^D: the normalised monocular-depth gradient magnitude, in [0, 1].

    Each frame is mapped to [0, 1] by its ``low``/``high`` quantiles (robust min-max), differentiated with a
    Sobel filter (kornia, normalised), and the magnitude is divided by its 99th percentile and clipped to [0,
    1]; a constant frame gives 0.

    Args:
        mono: (T, 1, H, W) monocular depth or disparity (either: only boundaries matter).

    Returns:
        (T, 1, H, W) G^D.
    """
    import kornia

    check_map("depth_gradient", "mono", mono, 1, batch="T")
    flat = mono.flatten(1).float()
    lo = torch.quantile(flat, low, dim=1).view(-1, 1, 1, 1).to(mono.dtype)
    hi = torch.quantile(flat, high, dim=1).view(-1, 1, 1, 1).to(mono.dtype)
    norm = ((mono - lo) / (hi - lo).clamp_min(eps)).clamp(0, 1)
    grad = kornia.filters.spatial_gradient(norm, mode="sobel", normalized=True)  # (T, 1, 2, H, W)
    mag = grad.pow(2).sum(2).add(eps * eps).sqrt() - eps
    ref = torch.quantile(mag.flatten(1).float(), 0.99, dim=1).view(-1, 1, 1, 1).to(mono.dtype)
    return torch.where(ref > eps, (mag / ref.clamp_min(eps)).clamp(0, 1), torch.zeros_like(mag))


def normalize_flow(
    flow: Tensor, *, scale_px: tuple[float, float] = (60.0, 36.0), ref_size: tuple[int, int] = (480, 720)
) -> Tensor:
    """FloVD-style flow normalisation ``sign(f) sqrt(|f| / s)`` clipped to [-1, 1].

    Args:
        flow: (T, 2, H, W) flow in pixels.
        scale_px: (s_x, s_y) at ``ref_size``; scaled by W / ref_W and H / ref_H so the result does not depend
            on size.
        ref_size: (H, W) at which ``scale_px`` holds.

    Returns:
        (T, 2, H, W) normalised flow.
    """
    check_map("normalize_flow", "flow", flow, 2, batch="T")
    H, W = flow.shape[-2:]
    s = flow.new_tensor([scale_px[0] * W / ref_size[1], scale_px[1] * H / ref_size[0]]).view(1, 2, 1, 1)
    return (torch.sign(flow) * torch.sqrt(flow.abs() / s)).clamp(-1, 1)


@torch.no_grad()
def adjacent_flows(frames: Tensor, teacher: FlowTeacher, *, chunk: int = 8) -> Tensor:
    """``F_t = teacher(I_t, I_{t+1})`` for t = 0..T-2.

    Args:
        frames: (T, 3, H, W) in [0, 1], T >= 2.
        teacher: any FlowTeacher, ``teacher(images_a, images_b) -> (B, 2, H, W)`` px.
        chunk: pairs per teacher call.

    Returns:
        (T - 1, 2, H, W) flow in pixels.
    """
    check_map("adjacent_flows", "frames", frames, 3, batch="T")
    if frames.shape[0] < 2:
        raise ShapeError(f"adjacent_flows: expected at least 2 frames, got {frames.shape[0]}.")
    out = []
    for i in range(0, frames.shape[0] - 1, chunk):
        j = min(i + chunk, frames.shape[0] - 1)
        f = teacher(frames[i:j], frames[i + 1 : j + 1])
        if f.shape != (j - i, 2, *frames.shape[-2:]):
            raise ShapeError(
                f"adjacent_flows: the teacher returned {tuple(f.shape)}, expected {(j - i, 2, *frames.shape[-2:])}."
            )
        out.append(f.to(frames.dtype))
    return torch.cat(out)


def build_flow_geometry(
    rendered_depth: Tensor,
    mono: Tensor,
    flows: Tensor,
    alphas: Tensor | None = None,
    *,
    mono_is_disparity: bool = True,
    rel_scale: float = 0.1,
    alpha_min: float = 0.5,
    flow_norm_px: tuple[float, float] = (60.0, 36.0),
) -> Tensor:
    """Q^F = concat(M^D, G^D, F_x, F_y) for one clip.

    Args:
        rendered_depth: (T, 1, H, W) rendered z-depth, <= 0 = empty.
        mono: (T, 1, H, W) monocular disparity (or depth, ``mono_is_disparity=False``) of the rendered frames.
        flows: (T - 1, 2, H, W) adjacent-frame flow in pixels (or (T, 2, H, W), already padded).
        alphas: (T, 1, H, W) rendered opacity, or None.

    Returns:
        (T, 4, H, W): M^D and G^D in [0, 1], normalised flow in [-1, 1]; the last frame's flow is zero.

    Raises:
        ShapeError: the frame counts or sizes disagree.
    """
    check_map("build_flow_geometry", "flows", flows, 2, batch="T")
    T, _, H, W = rendered_depth.shape
    if flows.shape[0] == T - 1:
        flows = torch.cat([flows, flows.new_zeros(1, 2, H, W)])
    if tuple(flows.shape) != (T, 2, H, W):
        raise ShapeError(
            f"build_flow_geometry: expected flows of shape ({T - 1} or {T}, 2, {H}, {W}), got {tuple(flows.shape)}."
        )
    m = depth_consistency(
        rendered_depth,
        mono,
        alphas,
        mono_is_disparity=mono_is_disparity,
        rel_scale=rel_scale,
        alpha_min=alpha_min,
    )
    g = depth_gradient(mono)
    return torch.cat([m, g, normalize_flow(flows, scale_px=flow_norm_px)], dim=1)


def latent_frame_indices(num_frames: int, temporal_compression: int = 4) -> list[int]:
    """The video frame that stands for each latent frame of a causal video VAE: 0, c, 2c, ... (T = c k + 1).

    Raises:
        ShapeError: ``num_frames`` is not of the form ``c k + 1``.
    """
    if num_frames < 1 or (num_frames - 1) % temporal_compression:
        raise ShapeError(
            f"latent_frame_indices: expected num_frames = {temporal_compression} k + 1 (e.g. 49), got {num_frames}."
        )
    return list(range(0, num_frames, temporal_compression))


def to_token_grid(x: Tensor, grid_hw: tuple[int, int], temporal_compression: int = 4) -> Tensor:
    """Resize a per-frame map to the DiT token grid: latent-frame representatives, then area resize.

    Args:
        x: (T, C, H, W) per video frame, T = c k + 1.
        grid_hw: (h, w) token grid (latent size / patch size).

    Returns:
        (F, C, h, w) with F = k + 1 latent frames.
    """
    idx = latent_frame_indices(x.shape[0], temporal_compression)
    return F.interpolate(x[idx], size=grid_hw, mode="area")


def endpoint_correspondences(
    depths: Tensor,
    cameras: Any,
    frame_indices: list[int],
    endpoints: tuple[int, int],
    grid_hw: tuple[int, int],
) -> tuple[Tensor, Tensor]:
    """Where each DiT token of the chosen frames lands in each endpoint view, by reprojection.

    A token's centre pixel is lifted with the rendered depth (nearest sample of the token's area-mean depth)
    at its frame's camera and projected into the endpoint cameras. Tokens with no depth or behind an endpoint
    camera are invalid (the local branch then sees an unbiased attention over that reference).

    Args:
        depths: (T, 1, H, W) rendered z-depth, <= 0 = empty.
        cameras: T cameras (``v2g.Cameras``, or anything ``camera_tensors`` accepts) at H x W.
        frame_indices: the F video frames to compute (e.g. :func:`latent_frame_indices`).
        endpoints: the two reference frame indices (r0, r1).
        grid_hw: (h, w) the token grid.

    Returns:
        coords (2, F, h, w, 2) endpoint positions normalised to [0, 1] (x / W, y / H), valid (2, F, h, w)
        bool.
    """
    from v2g.cameras import Cameras

    from ..data.cameras import camera_tensors

    check_map("endpoint_correspondences", "depths", depths, 1, batch="T")
    K, w2c = camera_tensors(cameras)
    T, _, H, W = depths.shape
    if K.shape[0] != T:
        raise ShapeError(f"endpoint_correspondences: expected {T} cameras, got {K.shape[0]}.")
    h, w = grid_hw
    d = F.interpolate(torch.where(depths > 0, depths, torch.zeros_like(depths)), size=(h, w), mode="area")
    cover = F.interpolate((depths > 0).to(depths.dtype), size=(h, w), mode="area")
    d = torch.where(cover > 0.5, d / cover.clamp_min(1e-6), torch.zeros_like(d))[
        frame_indices
    ]  # (F, 1, h, w)
    ys = (torch.arange(h, dtype=depths.dtype, device=depths.device) + 0.5) * (H / h)
    xs = (torch.arange(w, dtype=depths.dtype, device=depths.device) + 0.5) * (W / w)
    uv = (
        torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1)
        .reshape(1, h * w, 2)
        .expand(len(frame_indices), -1, -1)
    )
    src = Cameras(K[frame_indices], w2c[frame_indices], H, W)
    pts = src.unproject(uv, d.reshape(len(frame_indices), h * w))
    coords, valid = [], []
    for r in endpoints:
        dst = Cameras(K[[r]], w2c[[r]], H, W)
        puv, z = dst.project(pts.reshape(1, -1, 3))
        puv = puv.reshape(len(frame_indices), h, w, 2)
        z = z.reshape(len(frame_indices), h, w)
        norm = puv / puv.new_tensor([W, H])
        inside = (norm >= 0).all(-1) & (norm <= 1).all(-1)
        coords.append(norm)
        valid.append((d[:, 0] > 0) & (z > 1e-6) & inside)
    return torch.stack(coords), torch.stack(valid)
