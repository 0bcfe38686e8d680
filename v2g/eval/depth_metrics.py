"""Sparse-depth (and dense-depth) geometry metrics of the paper's appendix C, and Geo. Avg.

Protocol (appendix C), in the order the functions apply it:

1. :func:`sample_sparse_depth`: project SfM (or ground-truth) world points into each test view; the reference
   depth is the camera z of the point, the prediction is the rendered depth bilinearly sampled at the
   projected continuous coordinate. A point is valid when it projects inside the image, both depths are finite
   and ``> 0``, and the rendered opacity, bilinearly sampled at the same coordinate, is ``> 0.05``.
   :func:`dense_depth_samples` is the dense variant: every pixel of a ground-truth z-depth map (0 = no value).
2. :func:`pooled_depth_metrics`: per scene, intersect the valid points of all compared methods; per view, keep
   the nearest 85 % of the surviving points by reference depth (:func:`keep_nearest`); pool the kept points
   over scenes and views; compute the eight metrics (:func:`depth_errors`).
3. :func:`geo_avg`: the mean relative improvement of the eight metrics against a named baseline.

Convention:
    depth maps ``(V, 1, H, W)`` camera z (not ray length); ``<= 0`` or non-finite = invalid. Alpha
    ``(V, 1, H, W)`` in [0, 1]. ``K`` ``(V, 3, 3)`` px at the depth map's resolution (pixel centres at
    ``j + 0.5``), ``w2c`` ``(V, 4, 4)`` OpenCV world-to-camera. All metric arithmetic is float64.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from v2g._checks import check_map
from v2g.errors import ConfigError, ShapeError
from v2g.eval.projection import inside_image, project_points, sample_bilinear

__all__ = [
    "DEFAULT_KEEP_FRACTION",
    "DEFAULT_MIN_OPACITY",
    "DEPTH_METRICS",
    "HIGHER_IS_BETTER",
    "DepthSamples",
    "GeoAvg",
    "add_geo_avg",
    "dense_depth_samples",
    "depth_errors",
    "geo_avg",
    "intersect_valid",
    "keep_nearest",
    "pooled_depth_metrics",
    "sample_sparse_depth",
]

#: The eight metrics, in the paper's column order.
DEPTH_METRICS: tuple[str, ...] = (
    "abs_rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "median_rel",
    "delta1",
    "delta2",
    "delta3",
)
#: Metrics where a larger value is better (all others: smaller is better).
HIGHER_IS_BETTER: frozenset[str] = frozenset({"delta1", "delta2", "delta3"})
#: Appendix C: a point counts only where the rendered opacity exceeds this.
DEFAULT_MIN_OPACITY = 0.05
#: Appendix C: the nearest 85 % of the valid points by reference depth are kept.
DEFAULT_KEEP_FRACTION = 0.85


@dataclass(frozen=True)
class DepthSamples:
    """Reference and predicted depths of the same points in the same views, for one method and one scene.

    Attributes:
        reference: ``(V, N)`` float64 reference camera z (NaN where the point does not project into the view).
        prediction: ``(V, N)`` float64 predicted camera z (bilinear sample of the rendered depth).
        valid: ``(V, N)`` bool, the per-method validity of appendix C (inside, both finite and ``> 0``,
            opacity).
    """

    reference: torch.Tensor
    prediction: torch.Tensor
    valid: torch.Tensor

    def __post_init__(self) -> None:
        shapes = {tuple(self.reference.shape), tuple(self.prediction.shape), tuple(self.valid.shape)}
        if len(shapes) != 1 or self.reference.ndim != 2:
            raise ShapeError(
                "DepthSamples reference, prediction and valid must share one (V, N) shape, got "
                f"{tuple(self.reference.shape)}, {tuple(self.prediction.shape)}, {tuple(self.valid.shape)}",
                expected="(V, N) for all three",
                actual=sorted(shapes),
            )


def _valid_depth(d: torch.Tensor) -> torch.Tensor:
    return torch.isfinite(d) & (d > 0)


def sample_sparse_depth(
    points: torch.Tensor,
    K: torch.Tensor,
    w2c: torch.Tensor,
    depth: torch.Tensor,
    alpha: torch.Tensor | None,
    *,
    visible: torch.Tensor | None = None,
    min_opacity: float = DEFAULT_MIN_OPACITY,
) -> DepthSamples:
    """Reference and predicted depth of world points in each view (appendix C, step 1).

    The opacity is bilinearly sampled at the same continuous coordinate as the depth (our choice; the paper
    only says "the rendered opacity"), so both numbers describe the same surface location.

    Args:
        points: ``(N, 3)`` world points (SfM or ground truth), the world unit of ``w2c``.
        K: ``(V, 3, 3)`` intrinsics in pixels at the resolution of ``depth``.
        w2c: ``(V, 4, 4)`` world-to-camera poses, OpenCV axes.
        depth: ``(V, 1, H, W)`` rendered camera z-depth.
        alpha: ``(V, 1, H, W)`` rendered opacity in [0, 1]; ``None`` skips the opacity rule (not the paper
            protocol: only for renderers without alpha, and the report should say so).
        visible: optional ``(V, N)`` bool, e.g. "point ``n`` is observed in image ``v``" from the SfM tracks;
            points not visible are invalid. Without it, every point in front of the camera and inside the
            image counts, including points hidden behind nearer surfaces.
        min_opacity: strict lower bound on the sampled opacity (appendix C: 0.05).

    Returns:
        :class:`DepthSamples` with ``(V, N)`` tensors.

    Raises:
        ShapeError: a tensor has the wrong shape.
    """
    check_map("sample_sparse_depth", "depth", depth, 1, batch="V")
    V = depth.shape[0]
    if alpha is not None:
        check_map("sample_sparse_depth", "alpha", alpha, 1, batch="V")
        if alpha.shape != depth.shape:
            raise ShapeError(
                f"alpha must have the shape of depth {tuple(depth.shape)}, got {tuple(alpha.shape)}",
                expected=tuple(depth.shape),
                actual=alpha.shape,
            )
    if K.shape[0] != V:
        raise ShapeError(
            f"K must have V={V} views like depth, got {tuple(K.shape)}", expected=V, actual=K.shape
        )
    H, W = depth.shape[-2:]
    dev, f64 = depth.device, torch.float64  # everything follows the depth map's device
    uv, z = project_points(points.to(dev, f64), K.to(dev, f64), w2c.to(dev, f64))
    inside = inside_image(uv, H, W)
    pred = sample_bilinear(depth.to(torch.float64), uv)[:, 0]
    valid = inside & _valid_depth(z) & _valid_depth(pred)
    if alpha is not None:
        valid &= sample_bilinear(alpha.to(dev, f64), uv)[:, 0] > min_opacity
    if visible is not None:
        if visible.shape != z.shape:
            raise ShapeError(
                f"visible must have shape (V, N) = {tuple(z.shape)}, got {tuple(visible.shape)}",
                expected=tuple(z.shape),
                actual=visible.shape,
            )
        valid &= visible.to(dev, torch.bool)
    reference = torch.where(inside, z, torch.full_like(z, float("nan")))
    return DepthSamples(reference=reference, prediction=pred, valid=valid)


def dense_depth_samples(
    gt_depth: torch.Tensor,
    depth: torch.Tensor,
    alpha: torch.Tensor | None,
    *,
    min_opacity: float = DEFAULT_MIN_OPACITY,
) -> DepthSamples:
    """Dense variant: every pixel with a ground-truth depth is a point (no interpolation needed).

    Args:
        gt_depth: ``(V, 1, H, W)`` ground-truth camera z-depth, float32; ``0`` (or non-finite) = no value.
        depth: ``(V, 1, H, W)`` rendered camera z-depth at the same resolution.
        alpha: ``(V, 1, H, W)`` rendered opacity, or ``None`` to skip the opacity rule.
        min_opacity: strict lower bound on the opacity.

    Returns:
        :class:`DepthSamples` with ``N = H * W``.

    Raises:
        ShapeError: the maps do not share one ``(V, 1, H, W)`` shape.
    """
    check_map("dense_depth_samples", "gt_depth", gt_depth, 1, batch="V")
    for name, x in (("depth", depth), ("alpha", alpha)):
        if x is not None and x.shape != gt_depth.shape:
            raise ShapeError(
                f"{name} must have the shape of gt_depth {tuple(gt_depth.shape)}, got {tuple(x.shape)}; "
                "render at the ground-truth resolution",
                expected=tuple(gt_depth.shape),
                actual=x.shape,
            )
    ref = gt_depth.to(torch.float64).flatten(1)
    pred = depth.to(torch.float64).flatten(1)
    valid = _valid_depth(ref) & _valid_depth(pred)
    if alpha is not None:
        valid &= alpha.to(torch.float64).flatten(1) > min_opacity
    return DepthSamples(reference=ref, prediction=pred, valid=valid)


def intersect_valid(samples: Sequence[DepthSamples]) -> torch.Tensor:
    """Points valid for every compared method (appendix C: "the intersection of valid points across methods").

    Args:
        samples: one :class:`DepthSamples` per method, for the same scene, views and points.

    Returns:
        ``(V, N)`` bool.

    Raises:
        ConfigError: no samples, or the methods were sampled on different views/points (different shapes or
            reference depths).
    """
    if len(samples) == 0:
        raise ConfigError("intersect_valid needs at least one method's samples, got none")
    first = samples[0]
    mask = first.valid.clone()
    for s in samples[1:]:
        same_ref = s.reference.shape == first.reference.shape and torch.allclose(
            s.reference, first.reference, rtol=1e-9, atol=0.0, equal_nan=True
        )
        if not same_ref:
            raise ConfigError(
                "methods compared in one scene must use the same views and points (identical reference "
                f"depths); got shapes {tuple(first.reference.shape)} and {tuple(s.reference.shape)} or "
                "different values"
            )
        mask &= s.valid
    return mask


def keep_nearest(
    reference: torch.Tensor, valid: torch.Tensor, fraction: float = DEFAULT_KEEP_FRACTION
) -> torch.Tensor:
    """Keep, per view, the nearest ``fraction`` of the valid points by reference depth.

    Per view ``v`` with ``n`` valid points, ``k = max(1, floor(fraction * n + 1e-9))`` points are kept
    (``k = 0`` when ``n = 0``); ties at the cut are broken by point index (stable sort), so the result is
    deterministic.

    Args:
        reference: ``(V, N)`` reference depths.
        valid: ``(V, N)`` bool, the points eligible (after the intersection).
        fraction: in ``(0, 1]``; 1 keeps every valid point.

    Returns:
        ``(V, N)`` bool, a subset of ``valid``.

    Raises:
        ConfigError: ``fraction`` outside ``(0, 1]``.
        ShapeError: ``reference`` and ``valid`` differ in shape or are not 2-D.
    """
    if not (0.0 < fraction <= 1.0):
        raise ConfigError(f"fraction must be in (0, 1], got {fraction}", expected="(0, 1]", actual=fraction)
    if reference.ndim != 2 or reference.shape != valid.shape:
        raise ShapeError(
            f"reference and valid must share a (V, N) shape, got {tuple(reference.shape)} and "
            f"{tuple(valid.shape)}",
            expected="(V, N)",
            actual=(reference.shape, valid.shape),
        )
    key = torch.where(
        valid, reference.to(torch.float64), torch.full_like(reference, math.inf, dtype=torch.float64)
    )
    order = torch.argsort(key, dim=1, stable=True)
    n = valid.sum(dim=1)
    k = torch.floor(n.to(torch.float64) * fraction + 1e-9).to(torch.long).clamp(min=1)
    k = torch.where(n > 0, torch.minimum(k, n), n)
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(order.shape[1], device=order.device).expand_as(order))
    return valid & (rank < k[:, None])


def depth_errors(reference: torch.Tensor, prediction: torch.Tensor) -> dict[str, float]:
    """The eight depth metrics of appendix C (Eigen et al.) on pooled points.

    With reference ``d`` and prediction ``p`` (both ``> 0``), ``N`` points::

        abs_rel    = mean(|d - p| / d)          sq_rel   = mean((d - p)^2 / d)
        rmse       = sqrt(mean((d - p)^2))      rmse_log = sqrt(mean((log d - log p)^2))
        median_rel = median(|d - p| / d)        (mean of the two middle values for even N)
        delta_k    = mean(max(p / d, d / p) < 1.25^k),  k = 1, 2, 3

    Args:
        reference: ``(N,)`` reference depths ``> 0``.
        prediction: ``(N,)`` predicted depths ``> 0``.

    Returns:
        ``{name: value}`` for :data:`DEPTH_METRICS` plus ``"num_points"``; every metric is NaN when ``N = 0``.

    Raises:
        ShapeError: inputs are not matching 1-D tensors.
    """
    if reference.ndim != 1 or reference.shape != prediction.shape:
        raise ShapeError(
            f"reference and prediction must be matching 1-D tensors, got {tuple(reference.shape)} and "
            f"{tuple(prediction.shape)}",
            expected="(N,) and (N,)",
            actual=(reference.shape, prediction.shape),
        )
    n = int(reference.numel())
    if n == 0:
        out = {name: math.nan for name in DEPTH_METRICS}
        out["num_points"] = 0
        return out
    d = reference.detach().to("cpu", torch.float64)
    p = prediction.detach().to("cpu", torch.float64)
    diff = d - p
    rel = diff.abs() / d
    ratio = torch.maximum(p / d, d / p)
    out = {
        "abs_rel": rel.mean().item(),
        "sq_rel": (diff.square() / d).mean().item(),
        "rmse": diff.square().mean().sqrt().item(),
        "rmse_log": (d.log() - p.log()).square().mean().sqrt().item(),
        "median_rel": float(np.median(rel.numpy())),
    }
    for k in (1, 2, 3):
        out[f"delta{k}"] = (ratio < 1.25**k).to(torch.float64).mean().item()
    out["num_points"] = n
    return out


def pooled_depth_metrics(
    samples: Mapping[str, Sequence[DepthSamples]],
    *,
    keep_fraction: float = DEFAULT_KEEP_FRACTION,
    intersect: bool = True,
) -> dict[str, dict[str, float]]:
    """Appendix C, steps 2 and 3: intersection, nearest-85 % rule, pooling over scenes and views, metrics.

    Args:
        samples: ``{method: [DepthSamples of scene 0, scene 1, ...]}``; every method lists the same scenes in
            the same order (for one input-view setting).
        keep_fraction: fraction kept per view by :func:`keep_nearest` (0.85 as the paper for SfM points; 1.0
            is the natural choice for dense ground-truth depth, where the far-point outlier argument does not
            apply).
        intersect: use the intersection of the valid points across methods (the paper). ``False`` evaluates
            each method on its own valid points (only for a single method's diagnostics: the numbers are not
            comparable).

    Returns:
        ``{method: {metric: value, "num_points": n}}``; with ``intersect`` every method has the same
        ``num_points``.

    Raises:
        ConfigError: no methods, or methods with different numbers of scenes.
    """
    if len(samples) == 0:
        raise ConfigError("pooled_depth_metrics needs at least one method, got an empty mapping")
    names = list(samples)
    n_scenes = {name: len(samples[name]) for name in names}
    if len(set(n_scenes.values())) != 1:
        raise ConfigError(f"every method must list the same scenes, got scene counts {n_scenes}")
    refs: dict[str, list[torch.Tensor]] = {name: [] for name in names}
    preds: dict[str, list[torch.Tensor]] = {name: [] for name in names}
    for scene in range(n_scenes[names[0]]):
        per_method = [samples[name][scene] for name in names]
        common = intersect_valid(per_method) if intersect else None
        for name, s in zip(names, per_method, strict=True):
            mask = common if common is not None else s.valid
            kept = keep_nearest(s.reference, mask, keep_fraction)
            refs[name].append(s.reference[kept])
            preds[name].append(s.prediction[kept])
    return {name: depth_errors(torch.cat(refs[name]), torch.cat(preds[name])) for name in names}


@dataclass(frozen=True)
class GeoAvg:
    """Geo. Avg against a baseline.

    Attributes:
        value: mean of the defined per-metric improvements (a fraction: 0.1 = +10 %); NaN when none is
            defined.
        improvements: ``{metric: improvement}``, NaN where undefined.
        excluded: metrics left out of the mean because the improvement is undefined (see :func:`geo_avg`).
    """

    value: float
    improvements: dict[str, float]
    excluded: tuple[str, ...]


def geo_avg(
    metrics: Mapping[str, float], baseline: Mapping[str, float], names: Sequence[str] = DEPTH_METRICS
) -> GeoAvg:
    """Geo. Avg: the mean relative improvement of ``metrics`` over ``baseline`` (appendix C).

    Per metric with method value ``m`` and baseline value ``b``::

        lower is better  (abs_rel, sq_rel, rmse, rmse_log, median_rel):  I = (b - m) / b
        higher is better (delta1, delta2, delta3):                        I = (m - b) / b

    so a positive ``I`` is always an improvement. ``Geo. Avg = mean(I)`` over the eight metrics. When
    ``b = 0``: ``I = 0`` if ``m = 0`` too (no change); otherwise ``I`` is undefined (infinite), the metric is
    excluded from the mean and listed in :attr:`GeoAvg.excluded` (report it). Non-finite ``m`` or ``b`` are
    excluded the same way.

    Args:
        metrics: the method's metrics (at least ``names``).
        baseline: the baseline's metrics.
        names: metrics to average (default the eight of :data:`DEPTH_METRICS`).

    Returns:
        :class:`GeoAvg`.

    Raises:
        ConfigError: a metric in ``names`` is missing from either mapping.
    """
    improvements: dict[str, float] = {}
    excluded: list[str] = []
    for name in names:
        for where, mapping in (("metrics", metrics), ("baseline", baseline)):
            if name not in mapping:
                raise ConfigError(
                    f"geo_avg: metric {name!r} missing from {where}; got keys {sorted(mapping)}"
                )
        m, b = float(metrics[name]), float(baseline[name])
        if not (math.isfinite(m) and math.isfinite(b)):
            improvements[name] = math.nan
        elif b == 0.0:
            improvements[name] = 0.0 if m == 0.0 else math.nan
        else:
            improvements[name] = (m - b) / b if name in HIGHER_IS_BETTER else (b - m) / b
        if math.isnan(improvements[name]):
            excluded.append(name)
    defined = [v for v in improvements.values() if not math.isnan(v)]
    value = sum(defined) / len(defined) if defined else math.nan
    return GeoAvg(value=value, improvements=improvements, excluded=tuple(excluded))


def add_geo_avg(results: Mapping[str, Mapping[str, float]], baseline: str) -> dict[str, dict[str, float]]:
    """Copy ``results`` and add ``"geo_avg"`` (a fraction) to every method, against the method ``baseline``.

    Args:
        results: ``{method: metrics}`` as returned by :func:`pooled_depth_metrics`.
        baseline: the key of the baseline method (its own Geo. Avg is 0).

    Returns:
        ``{method: metrics + {"geo_avg": value}}``.

    Raises:
        ConfigError: ``baseline`` is not a key of ``results``.
    """
    if baseline not in results:
        raise ConfigError(f"baseline {baseline!r} is not one of the methods {sorted(results)}")
    out: dict[str, dict[str, float]] = {}
    for name, m in results.items():
        out[name] = {**m, "geo_avg": geo_avg(m, results[baseline]).value}
    return out
