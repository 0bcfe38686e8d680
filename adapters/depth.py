"""Depth providers: each host rasterizer's output turned into camera z-depth and alpha with gradients.

V2G needs, for a camera, the differentiable camera z-depth ``D`` (1, 1, H, W) and the accumulated opacity ``alpha``
(1, 1, H, W) (pixels with too little alpha have no defined depth). Every host returns something else:

============================  ==========================================  ========================================
host rasterizer               raw output                                  provider
============================  ==========================================  ========================================
2DGS (GenFusion)              ``surf_depth`` = sum w z / alpha,            :func:`surfel_depth`
                              ``rend_alpha``
graphdeco dr_aa (GSFixer,     ``depth`` = sum w / z (inverse, not          :func:`override_colours` +
upstream 3DGS)                alpha-normalised), no alpha                  :func:`depth_from_override` (extra pass)
guidedvd confidence           ``depth`` = sum w z (accumulated), ``alpha``  :func:`accumulated_depth`
gsplat                        ``RGB+ED`` channel 3 = sum w z / sum w,      :func:`gsplat_depth`
                              ``render_alphas``
============================  ==========================================  ========================================

``w_i = alpha_i T_i`` are the compositing weights and ``z_i`` each Gaussian's camera z. ``1 / inverse_depth`` is
**biased wherever alpha < 1** (it is ``z / alpha`` for one surface), hence the extra pass for dr_aa: with colours
``[z / s, 1, 0]`` on a black background the image is ``[sum w z / s, sum w, 0]``, so ``D = s img[0] / img[1]`` and
``alpha = img[1]`` exactly, and the gradient reaches the Gaussians through both the weights and ``z`` (computed here
from the means). :class:`HostRenderDepth` wraps a host ``render()`` into v2g's ``render_depth(cameras,
requires_grad)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from v2g import Cameras
from v2g.errors import ConfigError, ShapeError

__all__ = [
    "HostRenderDepth",
    "accumulated_depth",
    "depth_from_override",
    "gsplat_depth",
    "override_colours",
    "override_pass",
    "surfel_depth",
]

DepthAlpha = tuple[torch.Tensor, torch.Tensor]


def _map(fn: str, name: str, x: Any) -> torch.Tensor:
    """(1, 1, H, W) from a host's (1, H, W) or (H, W) map."""
    if not isinstance(x, torch.Tensor):
        raise ShapeError(
            f"{fn}: expected {name} to be a tensor, got {type(x).__name__}.", actual=type(x).__name__
        )
    if x.ndim == 2:
        x = x[None]
    if x.ndim == 3 and x.shape[0] == 1:
        return x[None]
    if x.ndim == 4 and x.shape[:2] == (1, 1):
        return x
    hint = " It looks channels-last (H, W, 1): permute(2, 0, 1)." if x.ndim == 3 and x.shape[-1] == 1 else ""
    raise ShapeError(
        f"{fn}: expected {name} of shape (1, H, W), got {tuple(x.shape)}.{hint}",
        expected="(1, H, W)",
        actual=tuple(x.shape),
    )


def _key(fn: str, pkg: Any, key: str) -> Any:
    if not isinstance(pkg, dict) or key not in pkg:
        keys = sorted(pkg) if isinstance(pkg, dict) else type(pkg).__name__
        raise ConfigError(
            f"{fn}: the render output has no {key!r} (got {keys}); name the host's key with "
            f"the depth_key/alpha_key arguments.",
            expected=key,
            actual=keys,
        )
    return pkg[key]


def surfel_depth(
    render_pkg: dict[str, Any], *, depth_key: str = "surf_depth", alpha_key: str = "rend_alpha"
) -> DepthAlpha:
    """2DGS (GenFusion): ``surf_depth`` is already alpha-normalised camera z (expected, or the median with
    ``depth_ratio=1``); ``rend_alpha`` is the accumulated opacity.

    Args:
        render_pkg: the dict 2DGS ``render()`` returns (``surf_depth`` and ``rend_alpha`` (1, H, W)).

    Returns:
        depth, alpha: (1, 1, H, W) each, with the host's gradients.
    """
    fn = "surfel_depth"
    return _map(fn, depth_key, _key(fn, render_pkg, depth_key)), _map(
        fn, alpha_key, _key(fn, render_pkg, alpha_key)
    )


def accumulated_depth(depth: torch.Tensor, alpha: torch.Tensor, *, eps: float = 1e-6) -> DepthAlpha:
    """guidedvd confidence rasterizer (and gsplat ``"D"``): accumulated ``sum w z`` and ``alpha`` -> expected z.

    Args:
        depth: (1, H, W) accumulated z-depth ``sum_i w_i z_i``.
        alpha: (1, H, W) accumulated opacity ``sum_i w_i``.
        eps: pixels with ``alpha <= eps`` get depth 0 (invalid).

    Returns:
        depth ``sum w z / alpha``, alpha: (1, 1, H, W) each.
    """
    fn = "accumulated_depth"
    depth, alpha = _map(fn, "depth", depth), _map(fn, "alpha", alpha)
    if depth.shape != alpha.shape:
        raise ShapeError(f"{fn}: depth {tuple(depth.shape)} and alpha {tuple(alpha.shape)} differ.")
    covered = alpha > eps
    return torch.where(covered, depth / torch.where(covered, alpha, torch.ones_like(alpha)), 0.0), alpha


def gsplat_depth(
    render_colors: torch.Tensor, render_alphas: torch.Tensor, *, render_mode: str = "RGB+ED"
) -> DepthAlpha:
    """gsplat ``rasterization`` outputs (channels last) -> expected z-depth and alpha, channels first.

    Args:
        render_colors: (C, H, W, X) from ``render_mode`` ``"RGB+ED"`` / ``"ED"`` (alpha-normalised z) or
            ``"RGB+D"`` / ``"D"`` (accumulated z, divided by alpha here); depth is the last channel.
        render_alphas: (C, H, W, 1).

    Returns:
        depth, alpha: (C, 1, H, W) each.
    """
    fn = "gsplat_depth"
    modes = {"RGB+ED": 4, "ED": 1, "RGB+D": 4, "D": 1}
    if render_mode not in modes:
        raise ConfigError(
            f"{fn}: expected render_mode in {sorted(modes)} (z-depth modes), got {render_mode!r}; "
            "'d'/'Ed' are ray distances, not z-depth.",
            expected=sorted(modes),
            actual=render_mode,
        )
    if render_colors.ndim != 4 or render_colors.shape[-1] != modes[render_mode]:
        raise ShapeError(
            f"{fn}: expected render_colors of shape (C, H, W, {modes[render_mode]}) for "
            f"{render_mode!r}, got {tuple(render_colors.shape)}.",
            actual=tuple(render_colors.shape),
        )
    if render_alphas.shape != (*render_colors.shape[:3], 1):
        raise ShapeError(
            f"{fn}: expected render_alphas of shape {(*render_colors.shape[:3], 1)}, got "
            f"{tuple(render_alphas.shape)}.",
            actual=tuple(render_alphas.shape),
        )
    depth = render_colors[..., -1:].permute(0, 3, 1, 2)
    alpha = render_alphas.permute(0, 3, 1, 2)
    if render_mode.endswith("+D") or render_mode == "D":
        covered = alpha > 1e-10
        depth = torch.where(covered, depth / torch.where(covered, alpha, torch.ones_like(alpha)), 0.0)
    return depth, alpha


def override_colours(
    means: torch.Tensor, world_view_transform: torch.Tensor, *, near: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-Gaussian override colours ``[z / s, 1, 0]`` for the depth-and-alpha pass of a colour-only rasterizer.

    Args:
        means: (N, 3) Gaussian centres (the gradient reaches them through z).
        world_view_transform: (4, 4) graphdeco row-vector view matrix (w2c transposed): ``z = [m, 1] @ wvt[:, 2]``.
        near: Gaussians at or behind this z get colour 0 (the rasterizer culls them anyway, at 0.2).

    Returns:
        colours (N, 3) in [0, 1] and the scale ``s`` (0-d, detached, the largest z in front of the camera), so that
        ``render(..., override_color=colours)`` on a black background gives ``[sum w z / s, alpha, 0]`` and values
        that a clamping ``render()`` leaves unchanged.
    """
    fn = "override_colours"
    if means.ndim != 2 or means.shape[1] != 3:
        raise ShapeError(
            f"{fn}: expected means of shape (N, 3), got {tuple(means.shape)}.",
            expected="(N, 3)",
            actual=tuple(means.shape),
        )
    if tuple(world_view_transform.shape) != (4, 4):
        raise ShapeError(
            f"{fn}: expected world_view_transform of shape (4, 4), got {tuple(world_view_transform.shape)}.",
            expected=(4, 4),
            actual=tuple(world_view_transform.shape),
        )
    wvt = world_view_transform.to(means)
    z = means @ wvt[:3, 2] + wvt[3, 2]
    front = z > near
    scale = z.detach()[front].max() if bool(front.any()) else torch.ones((), dtype=z.dtype, device=z.device)
    scale = scale.clamp_min(1e-6)
    zc = torch.where(front, z / scale, torch.zeros_like(z))
    return torch.stack([zc, torch.ones_like(zc), torch.zeros_like(zc)], dim=1), scale


def depth_from_override(image: torch.Tensor, scale: torch.Tensor | float, *, eps: float = 1e-6) -> DepthAlpha:
    """Depth and alpha from the override pass: ``D = s image[0] / image[1]``, ``alpha = image[1]``.

    Args:
        image: (3, H, W) rendered with :func:`override_colours` colours on a black background.
        scale: the ``s`` :func:`override_colours` returned.
        eps: pixels with ``alpha <= eps`` get depth 0.

    Returns:
        depth, alpha: (1, 1, H, W) each.
    """
    fn = "depth_from_override"
    if not isinstance(image, torch.Tensor) or image.ndim != 3 or image.shape[0] != 3:
        shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
        raise ShapeError(
            f"{fn}: expected image of shape (3, H, W), got {shape}.", expected="(3, H, W)", actual=shape
        )
    alpha = image[1:2][None]
    covered = alpha > eps
    depth = torch.where(
        covered, image[0:1][None] * scale / torch.where(covered, alpha, torch.ones_like(alpha)), 0.0
    )
    return depth, alpha


def override_pass(
    render: Callable[..., Any],
    view: Any,
    gaussians: Any,
    pipe: Any,
    background: Any,
    means: torch.Tensor,
    **render_kwargs: Any,
) -> DepthAlpha:
    """graphdeco dr_aa depth and alpha: the host's ``render()`` with :func:`override_colours` on a black background.

    Args:
        render: the host's ``render(viewpoint_camera, pc, pipe, bg_color, ..., override_color=...)``.
        view: the host camera (its ``world_view_transform`` gives z).
        gaussians, pipe: the host's.
        background: the host's background tensor (only its shape, dtype and device are used: the pass is on black).
        means: (N, 3) Gaussian centres (``gaussians.get_xyz``).
        **render_kwargs: e.g. ``separate_sh=False`` (graphdeco: ``dc`` is undefined with override colours otherwise).

    Returns:
        depth, alpha: (1, 1, H, W) each.
    """
    colours, scale = override_colours(means, view.world_view_transform)
    black = torch.zeros_like(background) if isinstance(background, torch.Tensor) else background
    pkg = render(view, gaussians, pipe, black, override_color=colours, **render_kwargs)
    return depth_from_override(pkg["render"] if isinstance(pkg, dict) else pkg[0], scale)


class HostRenderDepth:
    """v2g ``render_depth(cameras, requires_grad)`` built from a host renderer.

    Args:
        render_one: ``fn(cameras) -> (depth (1, 1, H, W), alpha (1, 1, H, W))`` for a batch of one camera, calling
            the host's own ``render()`` and one of this module's converters.

    Cameras are rendered one at a time (host renderers take one camera); the target view of a pair
    (``requires_grad=False``) runs under ``torch.no_grad``, the source view with gradients even inside a host's
    ``no_grad`` block.
    """

    def __init__(self, render_one: Callable[[Cameras], DepthAlpha]) -> None:
        if not callable(render_one):
            raise ConfigError(f"HostRenderDepth: expected a callable, got {type(render_one).__name__}.")
        self.render_one = render_one

    def __call__(self, cameras: Cameras, requires_grad: bool) -> DepthAlpha:
        if not isinstance(cameras, Cameras):
            raise ConfigError(f"HostRenderDepth: expected v2g.Cameras, got {type(cameras).__name__}.")
        depths, alphas = [], []
        with torch.set_grad_enabled(bool(requires_grad)):
            for i in range(len(cameras)):
                depth, alpha = self.render_one(cameras[i])
                depths.append(depth)
                alphas.append(alpha)
        return torch.cat(depths), torch.cat(alphas)
