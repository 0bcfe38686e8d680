"""SfM-track reprojection error (appendix C) and its heat maps.

For a pair of views (source ``a``, target ``b``) and the SfM tracks observed in both, each source observation
``p_a`` is lifted with the source's rendered depth sampled at ``p_a``, moved into the target camera and
projected: ``p_hat = pi_b(T_b T_a^-1 pi_a^-1(p_a, D_a(p_a)))``. The error is ``e = ||p_hat - p_b||_2`` in
target pixels, with ``p_b`` the target's SfM observation of the same track. A perfect depth map gives
``e = 0`` exactly (up to float rounding) whatever the cameras, so ``e`` measures the rendered geometry, not
the appearance.

Heat maps draw each track at ``p_b`` (or any coordinates the caller picks) on an image, coloured by
``e / vmax`` with an OpenCV colour map. Use one ``vmax`` for every compared method
(:func:`shared_error_scale`), as the paper does.

Convention:
    pixel coordinates ``(N, 2)`` continuous ``(x, y)`` with pixel centres at ``j + 0.5`` (COLMAP keypoints);
    ``K`` ``(3, 3)`` or ``(1, 3, 3)`` px at the depth map's resolution; ``w2c`` ``(4, 4)`` or ``(1, 4, 4)``
    OpenCV; depth/alpha ``(1, 1, H, W)``; images ``(3, H, W)`` in [0, 1]. PNGs are written as RGB via OpenCV.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from v2g.errors import ConfigError, ShapeError
from v2g.eval.depth_metrics import DEFAULT_MIN_OPACITY
from v2g.eval.projection import backproject_points, inside_image, project_points, sample_bilinear

__all__ = [
    "ReprojectionErrors",
    "reprojection_heatmap",
    "reprojection_summary",
    "save_png",
    "shared_error_scale",
    "track_reprojection_error",
]


@dataclass(frozen=True)
class ReprojectionErrors:
    """Per-track reprojection errors of one view pair.

    Attributes:
        error: ``(N,)`` float64 error in target pixels (NaN where not valid).
        valid: ``(N,)`` bool: the source observation lies on the image, the sampled depth is finite and
            ``> 0``, the sampled opacity exceeds the threshold, and the lifted point is in front of the target
            camera.
        uv_pred: ``(N, 2)`` float64 reprojected coordinates in the target view.
    """

    error: torch.Tensor
    valid: torch.Tensor
    uv_pred: torch.Tensor


def _one_view(name: str, x: torch.Tensor, n: int) -> torch.Tensor:
    if x.ndim == 2:
        x = x[None]
    if x.shape != (1, n, n):
        raise ShapeError(f"{name} must be ({n}, {n}) or (1, {n}, {n}), got {tuple(x.shape)}", actual=x.shape)
    return x.to(torch.float64)


def _check_uv(name: str, uv: torch.Tensor) -> None:
    if uv.ndim != 2 or uv.shape[-1] != 2:
        raise ShapeError(f"{name} must be (N, 2) pixel coordinates, got {tuple(uv.shape)}", actual=uv.shape)


def track_reprojection_error(
    uv_src: torch.Tensor,
    uv_dst: torch.Tensor,
    depth_src: torch.Tensor,
    K_src: torch.Tensor,
    w2c_src: torch.Tensor,
    K_dst: torch.Tensor,
    w2c_dst: torch.Tensor,
    *,
    alpha_src: torch.Tensor | None = None,
    min_opacity: float = DEFAULT_MIN_OPACITY,
) -> ReprojectionErrors:
    """Reprojection error of shared SfM tracks from a source view into a target view.

    Args:
        uv_src: ``(N, 2)`` source-view SfM observations (px, centres at ``j + 0.5``).
        uv_dst: ``(N, 2)`` target-view observations of the same tracks, same order.
        depth_src: ``(1, 1, H, W)`` rendered camera z-depth of the source view (bilinearly sampled at
            ``uv_src``).
        K_src: source intrinsics ``(3, 3)`` px at the depth map's resolution.
        w2c_src: source world-to-camera ``(4, 4)``.
        K_dst: target intrinsics ``(3, 3)`` px at the resolution of ``uv_dst``.
        w2c_dst: target world-to-camera ``(4, 4)``.
        alpha_src: optional ``(1, 1, H, W)`` rendered opacity; tracks with sampled opacity ``<= min_opacity``
            are invalid (the rule of the sparse-depth metrics).
        min_opacity: opacity threshold.

    Returns:
        :class:`ReprojectionErrors`. A reprojection that lands outside the target image still has a defined
        error and stays valid.

    Raises:
        ShapeError: a tensor has the wrong shape.
    """
    _check_uv("uv_src", uv_src)
    _check_uv("uv_dst", uv_dst)
    if uv_src.shape != uv_dst.shape:
        raise ShapeError(
            f"uv_src and uv_dst must list the same tracks, got {tuple(uv_src.shape)} and "
            f"{tuple(uv_dst.shape)}",
            actual=(uv_src.shape, uv_dst.shape),
        )
    if depth_src.ndim != 4 or depth_src.shape[:2] != (1, 1):
        raise ShapeError(
            f"depth_src must be (1, 1, H, W), got {tuple(depth_src.shape)}", actual=depth_src.shape
        )
    Ks, Ts, Kd, Td = (
        _one_view(n, x, s)
        for n, x, s in (
            ("K_src", K_src, 3),
            ("w2c_src", w2c_src, 4),
            ("K_dst", K_dst, 3),
            ("w2c_dst", w2c_dst, 4),
        )
    )
    H, W = depth_src.shape[-2:]
    dev = depth_src.device  # everything follows the depth map's device
    Ks, Ts, Kd, Td = Ks.to(dev), Ts.to(dev), Kd.to(dev), Td.to(dev)
    uv_s = uv_src.to(dev, torch.float64)[None]
    d = sample_bilinear(depth_src.to(torch.float64), uv_s)[0, 0]
    valid = inside_image(uv_s[0], H, W) & torch.isfinite(d) & (d > 0)
    if alpha_src is not None:
        if alpha_src.shape != depth_src.shape:
            raise ShapeError(
                f"alpha_src must have the shape of depth_src {tuple(depth_src.shape)}, got "
                f"{tuple(alpha_src.shape)}",
                actual=alpha_src.shape,
            )
        valid &= sample_bilinear(alpha_src.to(dev, torch.float64), uv_s)[0, 0] > min_opacity
    world = backproject_points(uv_s, torch.where(valid, d, torch.ones_like(d))[None], Ks, Ts)[0]
    uv_pred, z_dst = project_points(world, Kd, Td)
    uv_pred, z_dst = uv_pred[0], z_dst[0]
    valid &= z_dst > 0
    err = (uv_pred - uv_dst.to(dev, torch.float64)).norm(dim=-1)
    valid &= torch.isfinite(err)
    err = torch.where(valid, err, torch.full_like(err, math.nan))
    return ReprojectionErrors(error=err, valid=valid, uv_pred=uv_pred)


def reprojection_summary(errors: ReprojectionErrors) -> dict[str, float]:
    """Per-view numbers of a pair's reprojection errors.

    Args:
        errors: from :func:`track_reprojection_error`.

    Returns:
        ``{"mean", "median", "p90", "rmse"}`` in pixels over the valid tracks (NaN when none), plus
        ``"num_valid"`` and ``"num_tracks"``.
    """
    e = errors.error[errors.valid].detach().cpu().numpy()
    out: dict[str, float] = {"num_valid": int(e.size), "num_tracks": int(errors.valid.numel())}
    if e.size == 0:
        out.update(mean=math.nan, median=math.nan, p90=math.nan, rmse=math.nan)
    else:
        out.update(
            mean=float(e.mean()),
            median=float(np.median(e)),
            p90=float(np.percentile(e, 90)),
            rmse=float(np.sqrt(np.mean(e**2))),
        )
    return out


def shared_error_scale(errors: Iterable[ReprojectionErrors], percentile: float = 95.0) -> float:
    """One colour-scale maximum for the heat maps of all compared methods.

    Args:
        errors: the :class:`ReprojectionErrors` of every method (and view) that will share the scale.
        percentile: the percentile of the pooled valid errors used as ``vmax`` (100 = the maximum); a
            percentile keeps one outlier from washing out every map.

    Returns:
        ``vmax`` in pixels (``1.0`` when there is no valid error or all are 0, so the scale stays usable).

    Raises:
        ConfigError: ``percentile`` outside ``(0, 100]``.
    """
    if not (0.0 < percentile <= 100.0):
        raise ConfigError(
            f"percentile must be in (0, 100], got {percentile}", expected="(0, 100]", actual=percentile
        )
    pooled = [e.error[e.valid].detach().cpu().numpy() for e in errors]
    values = np.concatenate(pooled) if pooled else np.zeros(0)
    if values.size == 0:
        return 1.0
    vmax = float(np.percentile(values, percentile))
    return vmax if vmax > 0 else 1.0


def reprojection_heatmap(
    uv: torch.Tensor,
    error: torch.Tensor,
    valid: torch.Tensor,
    *,
    vmax: float,
    image: torch.Tensor | None = None,
    size: tuple[int, int] | None = None,
    radius: int = 3,
    colormap: int = cv2.COLORMAP_TURBO,
    colorbar: bool = True,
) -> np.ndarray:
    """Draw per-track errors as coloured dots on an image.

    Args:
        uv: ``(N, 2)`` where to draw each track (px, centres at ``j + 0.5``), usually the target observations.
        error: ``(N,)`` errors in pixels.
        valid: ``(N,)`` bool; invalid tracks are not drawn.
        vmax: the error mapped to the top of the colour map (share it between methods); larger errors
            saturate.
        image: optional ``(3, H, W)`` background in [0, 1], shown desaturated and dimmed; else a dark grey
            canvas.
        size: ``(H, W)`` of the canvas when ``image`` is ``None``.
        radius: dot radius in pixels.
        colormap: an OpenCV colour map id (default ``cv2.COLORMAP_TURBO``).
        colorbar: append a vertical colour bar labelled ``0`` and ``vmax``.

    Returns:
        ``(H, W', 3)`` uint8 RGB (``W' = W`` + the bar's width when ``colorbar``). Dots are drawn in order of
        increasing error, so large errors stay visible on top.

    Raises:
        ConfigError: ``vmax <= 0`` or neither ``image`` nor ``size`` given.
        ShapeError: inconsistent shapes.
    """
    if not (vmax > 0 and math.isfinite(vmax)):
        raise ConfigError(f"vmax must be a finite value > 0, got {vmax}", expected="> 0", actual=vmax)
    _check_uv("uv", uv)
    if error.shape != uv.shape[:1] or valid.shape != uv.shape[:1]:
        raise ShapeError(
            f"error and valid must be ({uv.shape[0]},) like uv, got {tuple(error.shape)} and "
            f"{tuple(valid.shape)}",
            actual=(error.shape, valid.shape),
        )
    if image is not None:
        if image.ndim != 3 or image.shape[0] != 3:
            raise ShapeError(
                f"image must be (3, H, W) in [0, 1], got {tuple(image.shape)}", actual=image.shape
            )
        gray = image.detach().to("cpu", torch.float64).clamp(0, 1).mean(dim=0).numpy()
        canvas = np.repeat((40 + 0.5 * 255 * gray).astype(np.uint8)[..., None], 3, axis=2)
    elif size is not None:
        canvas = np.full((int(size[0]), int(size[1]), 3), 40, dtype=np.uint8)
    else:
        raise ConfigError("reprojection_heatmap needs image (3, H, W) or size (H, W) for the canvas")
    H, W = canvas.shape[:2]
    e = error.detach().to("cpu", torch.float64).numpy()
    ok = valid.detach().cpu().numpy().astype(bool) & np.isfinite(e)
    pts = uv.detach().to("cpu", torch.float64).numpy()
    levels = np.clip(np.nan_to_num(e / vmax), 0.0, 1.0)
    colours = cv2.applyColorMap(np.round(levels * 255).astype(np.uint8)[:, None], colormap)[:, 0, ::-1]  # RGB
    for i in np.argsort(np.where(ok, e, -np.inf), kind="stable"):
        if not ok[i]:
            continue
        # Continuous coordinate u covers pixel floor(u): draw at that pixel index.
        x, y = int(math.floor(pts[i, 0])), int(math.floor(pts[i, 1]))
        if 0 <= x < W and 0 <= y < H:
            cv2.circle(
                canvas, (x, y), radius, tuple(int(c) for c in colours[i]), thickness=-1, lineType=cv2.LINE_AA
            )
    if colorbar:
        canvas = np.concatenate([canvas, _colour_bar(H, vmax, colormap)], axis=1)
    return canvas


def _colour_bar(height: int, vmax: float, colormap: int, width: int = 56) -> np.ndarray:
    bar = np.full((height, width, 3), 255, dtype=np.uint8)
    top, bottom = 12, max(13, height - 12)
    ramp = np.linspace(255, 0, bottom - top).astype(np.uint8)[:, None]
    bar[top:bottom, 4:16] = cv2.applyColorMap(ramp, colormap)[:, :, ::-1]
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.32
    cv2.putText(bar, f"{vmax:.3g}px", (18, top + 8), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(bar, "0", (18, bottom), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


def save_png(path: str | os.PathLike[str], rgb: np.ndarray) -> None:
    """Write an ``(H, W, 3)`` uint8 RGB array as a PNG (OpenCV, so converted to BGR on the way).

    Args:
        path: output file; parent folders are created.
        rgb: ``(H, W, 3)`` uint8 RGB.

    Raises:
        ShapeError: not an ``(H, W, 3)`` uint8 array.
        OSError: OpenCV could not write the file.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ShapeError(
            f"rgb must be an (H, W, 3) uint8 array, got {rgb.shape} {rgb.dtype}", actual=rgb.shape
        )
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if not cv2.imwrite(path, np.ascontiguousarray(rgb[:, :, ::-1])):
        raise OSError(f"OpenCV could not write {path!r}")
