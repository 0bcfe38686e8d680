"""The renderer interface every backend implements (the factory is :mod:`.factory`).

A renderer turns a set of 3D Gaussians and a batch of C pinhole cameras into RGB, expected camera z-depth and
accumulated opacity, differentiably in all five Gaussian parameter groups, plus the per-Gaussian screen-space
quantities that 3DGS adaptive density control needs (projected centres whose gradient the caller may retain, and
screen radii).

Convention:
    - ``viewmats`` (C, 4, 4) world-to-camera, OpenCV axes (x right, y down, z forward): ``X_cam = R X_w + t``
      (= gsplat ``viewmats``, = COLMAP ``cam_from_world``).
    - ``Ks`` (C, 3, 3) in pixels for the rendered resolution; pixel index j has its centre at j + 0.5.
    - ``quats`` (N, 4) are w, x, y, z and need not be normalised; ``scales`` (N, 3) are activated (world units,
      not log); ``opacities`` (N,) are activated (in [0, 1], not logits).
    - ``colors`` (N, K, 3) are SH coefficients with K = (sh_degree + 1) ** 2 when ``sh_degree`` is given (the
      colour is SH(view direction) + 0.5 clamped at 0, gsplat's convention), or (N, 3) plain RGB otherwise.
    - Outputs are channels-first: ``rgb`` (C, 3, H, W), ``depth`` and ``alpha`` (C, 1, H, W).

Example:
    >>> from v2g.reference_pipelines.render import make_renderer
    >>> render = make_renderer("cpu")
    >>> out = render(means, quats, scales, opacities, colors, viewmats, Ks, 64, 48)  # doctest: +SKIP
    >>> out.rgb.shape, out.depth.shape  # doctest: +SKIP
    (torch.Size([C, 3, 48, 64]), torch.Size([C, 1, 48, 64]))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from torch import Tensor

from .inputs import RenderCall, check_render_inputs

__all__ = ["RenderCall", "RenderOutput", "Renderer", "RendererBase"]


@dataclass
class RenderOutput:
    """What a renderer returns for C cameras and N Gaussians.

    Attributes:
        rgb: (C, 3, H, W) composited colour, ``sum_i w_i c_i + (1 - alpha) * background`` (background 0 when none
            is given); not clamped to [0, 1] (SH colours may exceed 1 early in training).
        depth: (C, 1, H, W) expected camera z-depth ``sum_i w_i z_i / alpha`` (gsplat render mode "ED"); exactly 0
            where ``alpha < 1e-6``. ``w_i = alpha_i T_i`` are the compositing weights.
        alpha: (C, 1, H, W) accumulated opacity ``sum_i w_i`` in [0, 1].
        means2d: (C, N, 2) projected Gaussian centres in pixels (x, y). A non-leaf tensor in the autograd graph
            whenever any input requires grad: call ``out.means2d.retain_grad()`` before ``backward()`` and read
            ``out.means2d.grad`` for densification (its rows are 0 for Gaussians culled in that camera; the values
            of culled rows are whatever the projection gives and carry no meaning).
        radii: (C, N) int32 screen-space radius in pixels, the larger of gsplat 1.5's per-axis radii
            ``ceil(extend * sqrt(cov2d_aa))`` with ``extend = min(3.33, sqrt(2 ln(255 opacity)))`` on the
            low-pass-dilated 2D covariance; 0 means culled or not visible in that camera.
        width: the rendered image width W in pixels (densification normalises means2d gradients by it).
        height: the rendered image height H in pixels.
    """

    rgb: Tensor
    depth: Tensor
    alpha: Tensor
    means2d: Tensor
    radii: Tensor
    width: int
    height: int

    @property
    def n_cameras(self) -> int:
        """The number of cameras C rendered (gsplat's ``info["n_cameras"]``)."""
        return int(self.rgb.shape[0])

    @property
    def visible(self) -> Tensor:
        """(C, N) bool: Gaussian i contributes a footprint to camera c (``radii > 0``)."""
        return self.radii > 0

    def strategy_info(self) -> dict[str, object]:
        """The ``info`` dict gsplat's densification strategies read (``DefaultStrategy`` with ``packed=False``).

        ``radii`` is repeated to gsplat 1.5's per-axis layout (C, N, 2); strategies only use its max and its
        ``> 0`` test, which the repetition preserves. Call ``out.means2d.retain_grad()`` before ``backward()``.
        """
        return {
            "width": self.width,
            "height": self.height,
            "n_cameras": self.n_cameras,
            "radii": self.radii[..., None].expand(*self.radii.shape, 2),
            "means2d": self.means2d,
            "gaussian_ids": None,
        }


@runtime_checkable
class Renderer(Protocol):
    """A differentiable Gaussian-splat renderer (see the module docstring for the conventions)."""

    def __call__(
        self,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        opacities: Tensor,
        colors: Tensor,
        viewmats: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        *,
        sh_degree: int | None = None,
        backgrounds: Tensor | None = None,
        near_plane: float = 0.01,
        far_plane: float = 1e10,
    ) -> RenderOutput:
        """Render N Gaussians into C cameras.

        Args:
            means: (N, 3) world-space centres.
            quats: (N, 4) rotations as quaternions w, x, y, z (normalised internally).
            scales: (N, 3) activated standard deviations along the local axes, world units.
            opacities: (N,) activated opacities in [0, 1].
            colors: (N, K, 3) SH coefficients with K >= (sh_degree + 1) ** 2 when ``sh_degree`` is given, or (N, 3)
                RGB when ``sh_degree`` is None.
            viewmats: (C, 4, 4) world-to-camera, OpenCV axes.
            Ks: (C, 3, 3) intrinsics in pixels, pixel centres at j + 0.5.
            width: image width W in pixels.
            height: image height H in pixels.
            sh_degree: SH degree 0..3 to evaluate, or None for plain RGB colours.
            backgrounds: (C, 3) background colour per camera, or None for black.
            near_plane: Gaussians with camera z <= near_plane are culled.
            far_plane: Gaussians with camera z >= far_plane are culled.

        Returns:
            A :class:`RenderOutput`.
        """
        ...


class RendererBase:
    """Base of the shipped backends: implements the :class:`Renderer` call once, validates it, and hands a
    :class:`RenderCall` to :meth:`render`."""

    def __call__(
        self,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        opacities: Tensor,
        colors: Tensor,
        viewmats: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        *,
        sh_degree: int | None = None,
        backgrounds: Tensor | None = None,
        near_plane: float = 0.01,
        far_plane: float = 1e10,
    ) -> RenderOutput:
        """Render; see :meth:`Renderer.__call__` (raises ShapeError, ConfigError, DeviceError on bad input)."""
        call = RenderCall(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds,
            near_plane, far_plane,
        )  # fmt: skip
        check_render_inputs(type(self).__name__, call)
        return self.render(call)

    def render(self, call: RenderCall) -> RenderOutput:
        """Render a validated call (implemented by each backend)."""
        raise NotImplementedError
