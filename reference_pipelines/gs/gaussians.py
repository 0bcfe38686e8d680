"""The 3D Gaussian scene: raw parameters, their activations, and initialisation from points.

Parameters are stored raw, as in 3DGS, and activated on read:

==============  ==========  ===================================================================
name            shape       meaning (activation)
==============  ==========  ===================================================================
``means``       (N, 3)      world-space centres
``scales``      (N, 3)      log standard deviations along the local axes (``exp``), world units
``quats``       (N, 4)      rotation w, x, y, z (the renderer normalises)
``opacities``   (N,)        opacity logits (``sigmoid``)
``sh0``         (N, 1, 3)   DC spherical-harmonic coefficient per channel
``shN``         (N, K-1, 3) higher SH coefficients, K = (sh_degree + 1) ** 2
==============  ==========  ===================================================================

Colour follows gsplat/3DGS: ``rgb = SH(view dir) + 0.5`` clamped at 0, so an RGB value c has ``sh0 = (c - 0.5) / C0``.

Initialisation (3DGS): one Gaussian per point, isotropic scale = the RMS distance to the ``knn`` nearest neighbours
(clamped to ``[scale_min, scale_max]`` x scene extent), identity rotation, opacity 0.1, colour from the point. The
sparse-view-honest point set is the SfM points seen by at least two *training* views
(:func:`v2g.reference_pipelines.data.splits.init_points_mask`); the full SfM cloud is triangulated from every image of the scene, test views
included, and so leaks held-out geometry into a "3-view" reconstruction.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from torch import Tensor, nn

from v2g.errors import ConfigError, ShapeError

from ..config import InitConfig

__all__ = [
    "SH_C0",
    "GaussianModel",
    "initial_points",
    "knn_scales",
    "random_points",
    "rgb_to_sh0",
    "sh0_to_rgb",
]

SH_C0 = 0.28209479177387814
"""The degree-0 real spherical-harmonic basis constant 1 / (2 sqrt(pi))."""

PARAM_NAMES = ("means", "scales", "quats", "opacities", "sh0", "shN")


def rgb_to_sh0(rgb: Tensor) -> Tensor:
    """RGB in [0, 1] (..., 3) to the DC SH coefficient that renders it (gsplat/3DGS convention)."""
    return (rgb - 0.5) / SH_C0


def sh0_to_rgb(sh0: Tensor) -> Tensor:
    """Inverse of :func:`rgb_to_sh0` (before clamping)."""
    return sh0 * SH_C0 + 0.5


class GaussianModel(nn.Module):
    """N anisotropic 3D Gaussians with view-dependent colour (spherical harmonics up to ``sh_degree``).

    Args:
        params: the raw tensors named in the module docstring (``means``, ``scales``, ``quats``, ``opacities``,
            ``sh0``, ``shN``); each becomes an ``nn.Parameter`` in ``self.params``.
        sh_degree: the largest SH degree the model stores (0..3).

    Raises:
        ShapeError: a tensor is missing or has the wrong shape.
    """

    def __init__(self, params: dict[str, Tensor], sh_degree: int = 3) -> None:
        super().__init__()
        missing = [k for k in PARAM_NAMES if k not in params]
        if missing:
            raise ShapeError(f"GaussianModel: missing parameter(s) {missing}; expected {list(PARAM_NAMES)}.")
        n = int(params["means"].shape[0])
        k = (sh_degree + 1) ** 2
        expected = {
            "means": (n, 3),
            "scales": (n, 3),
            "quats": (n, 4),
            "opacities": (n,),
            "sh0": (n, 1, 3),
            "shN": (n, k - 1, 3),
        }
        for name, shape in expected.items():
            if tuple(params[name].shape) != shape:
                raise ShapeError(
                    f"GaussianModel: expected {name} of shape {shape} (N={n}, sh_degree={sh_degree}), got "
                    f"{tuple(params[name].shape)}.",
                    expected=shape,
                    actual=tuple(params[name].shape),
                )
        self.sh_degree = int(sh_degree)
        self.params = nn.ParameterDict({k_: nn.Parameter(params[k_].detach().clone()) for k_ in PARAM_NAMES})

    def __len__(self) -> int:
        return int(self.params["means"].shape[0])

    @property
    def means(self) -> Tensor:
        """(N, 3) centres."""
        return self.params["means"]

    @property
    def quats(self) -> Tensor:
        """(N, 4) raw quaternions w, x, y, z (not normalised)."""
        return self.params["quats"]

    @property
    def scales(self) -> Tensor:
        """(N, 3) activated scales (standard deviations, world units)."""
        return torch.exp(self.params["scales"])

    @property
    def opacities(self) -> Tensor:
        """(N,) activated opacities in (0, 1)."""
        return torch.sigmoid(self.params["opacities"])

    @property
    def colors(self) -> Tensor:
        """(N, K, 3) all SH coefficients, DC first."""
        return torch.cat([self.params["sh0"], self.params["shN"]], dim=1)

    @classmethod
    def from_points(
        cls,
        points: Tensor,
        rgb: Tensor,
        *,
        scene_extent: float,
        cfg: InitConfig | None = None,
        sh_degree: int = 3,
    ) -> GaussianModel:
        """One Gaussian per point, the 3DGS way (see the module docstring).

        Args:
            points: (N, 3) float positions, world units.
            rgb: (N, 3) colours in [0, 1].
            scene_extent: the scene radius that the scale clamps are fractions of (> 0).
            cfg: opacity, kNN and clamp settings; defaults to :class:`InitConfig`.
            sh_degree: the largest SH degree to allocate (0..3).

        Returns:
            A float32 model on ``points.device``.

        Raises:
            ShapeError: ``points`` or ``rgb`` are not (N, 3) with the same N >= 1.
            ConfigError: ``scene_extent`` is not positive.
        """
        cfg = cfg or InitConfig()
        if points.ndim != 2 or points.shape[-1] != 3 or points.shape[0] < 1:
            raise ShapeError(
                f"GaussianModel.from_points: expected points of shape (N, 3), N >= 1, got {tuple(points.shape)}.",
                expected="(N, 3)",
                actual=tuple(points.shape),
            )
        if tuple(rgb.shape) != tuple(points.shape):
            raise ShapeError(
                f"GaussianModel.from_points: expected rgb of shape {tuple(points.shape)} like points, got "
                f"{tuple(rgb.shape)}.",
                expected=tuple(points.shape),
                actual=tuple(rgb.shape),
            )
        if not (scene_extent > 0 and math.isfinite(scene_extent)):
            raise ConfigError(
                f"GaussianModel.from_points: expected a positive finite scene_extent, got {scene_extent}.",
                expected="> 0",
                actual=scene_extent,
            )
        points = points.float()
        n = points.shape[0]
        dist = knn_scales(points, cfg.knn)
        dist = dist.clamp(cfg.scale_min * scene_extent, cfg.scale_max * scene_extent)
        k = (sh_degree + 1) ** 2
        quats = torch.zeros(n, 4, device=points.device)
        quats[:, 0] = 1.0
        params = {
            "means": points,
            "scales": torch.log(dist)[:, None].repeat(1, 3),
            "quats": quats,
            "opacities": torch.full((n,), math.log(cfg.opacity / (1.0 - cfg.opacity)), device=points.device),
            "sh0": rgb_to_sh0(rgb.float().clamp(0.0, 1.0))[:, None, :],
            "shN": torch.zeros(n, k - 1, 3, device=points.device),
        }
        return cls(params, sh_degree=sh_degree)


def knn_scales(points: Tensor, k: int = 3) -> Tensor:
    """The RMS distance of each point to its ``k`` nearest other points (the 3DGS initial scale).

    Args:
        points: (N, 3) positions.
        k: neighbours (clipped to N - 1; a single point gets scale 1).

    Returns:
        (N,) float32 distances on ``points.device``; duplicate points give 0 (the caller clamps).
    """
    n = int(points.shape[0])
    if n < 2:
        return torch.ones(n, device=points.device)
    k = min(k, n - 1)
    from scipy.spatial import cKDTree  # scipy comes with scikit-image (the `pipeline` extra)

    xyz = points.detach().cpu().double().numpy()
    dist, _ = cKDTree(xyz).query(xyz, k=k + 1)  # column 0 is the point itself
    rms = np.sqrt((np.asarray(dist)[:, 1:] ** 2).mean(axis=1))
    return torch.from_numpy(rms).float().to(points.device)


def random_points(
    n: int, center: Tensor, half_size: float, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """``n`` points uniform in the cube ``center +- half_size`` with uniform random colours (gsplat's random init).

    Returns:
        points (n, 3) and rgb (n, 3) float32 on the CPU.
    """
    pts = center.float().cpu() + half_size * (torch.rand(n, 3, generator=generator) * 2.0 - 1.0)
    return pts, torch.rand(n, 3, generator=generator)


def initial_points(
    cfg: InitConfig,
    *,
    points: Tensor | None,
    rgb: Tensor | None,
    seen_by_training_views: Tensor | None,
    center: Tensor,
    scene_extent: float,
    generator: torch.Generator,
) -> tuple[Tensor, Tensor, str]:
    """The point set the Gaussians start from, by ``cfg.method`` (see :class:`~.config.InitConfig`).

    Args:
        cfg: the initialisation settings.
        points: (P, 3) SfM points or None when the scene has none.
        rgb: (P, 3) their colours in [0, 1].
        seen_by_training_views: (P,) bool, the points whose track holds at least ``cfg.min_views`` training views
            (:func:`~v2g.reference_pipelines.data.splits.init_points_mask`); needed by ``"sfm-train"``.
        center: (3,) the scene centre (random init).
        scene_extent: the scene radius (random init).
        generator: the seeded CPU generator for subsampling and random points.

    Returns:
        points (M, 3), rgb (M, 3) on the CPU, and the method actually used (``"random"`` after a fallback, which
        also warns).

    Raises:
        ConfigError: ``"sfm-train"`` without track information.
    """
    method = cfg.method
    if method in ("sfm-train", "sfm-all"):
        if points is None or rgb is None or len(points) == 0:
            chosen = None
        elif method == "sfm-train":
            if seen_by_training_views is None or seen_by_training_views.shape != (len(points),):
                raise ConfigError(
                    "initial_points: init method 'sfm-train' needs a (P,) mask of the points seen by the training "
                    "views (seen_by_training_views, from the SfM tracks); use 'sfm-all' or 'random' for a point "
                    "cloud without tracks.",
                    expected=f"({len(points)},) bool",
                    actual=None if seen_by_training_views is None else tuple(seen_by_training_views.shape),
                )
            keep = seen_by_training_views.bool().cpu()
            chosen = (points[keep], rgb[keep])
        else:
            chosen = (points, rgb)
        if chosen is None or len(chosen[0]) < cfg.min_points:
            found = 0 if chosen is None else len(chosen[0])
            warnings.warn(
                f"initial_points: only {found} SfM points for init method {method!r} (< init.min_points = "
                f"{cfg.min_points}); falling back to {cfg.random_points} random points.",
                stacklevel=2,
            )
        else:
            pts, col = chosen[0].float().cpu(), chosen[1].float().cpu()
            if len(pts) > cfg.max_points:
                idx = torch.randperm(len(pts), generator=generator)[: cfg.max_points].sort().values
                pts, col = pts[idx], col[idx]
            return pts, col, method
    pts, col = random_points(cfg.random_points, center, cfg.random_extent * scene_extent, generator)
    return pts, col, "random"
