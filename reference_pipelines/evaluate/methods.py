"""The metrics of several methods on the same views (appendix C's intersection across methods), and heat maps."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

import v2g.eval as ve
from v2g.errors import ConfigError
from v2g.eval.table import DEFAULT_COLUMNS

from .views import EvalScene, ViewRenders

__all__ = [
    "EVAL_COLUMNS",
    "REPROJ_KEYS",
    "evaluate_methods",
    "reprojection_errors",
    "slug",
    "sparse_abs_rel",
    "write_reprojection_maps",
]

REPROJ_KEYS = ("mean", "median", "p90", "rmse")
#: Columns of ``metrics.md`` (the paper's, without ms/step, plus the mean track reprojection error).
EVAL_COLUMNS = (*[c for c in DEFAULT_COLUMNS if c != "ms_per_step"], "reproj_mean", "num_points")


def sparse_abs_rel(renders: ViewRenders, ev: EvalScene) -> float:
    """AbsRel of one method on its own valid SfM points (nearest 85 % per view): the training-curve metric.

    Not comparable across methods (no intersection); the tables use :func:`evaluate_methods`.
    """
    s = ve.sample_sparse_depth(ev.points, ev.K, ev.w2c, renders.depth, renders.alpha, visible=ev.visible)
    return float(ve.pooled_depth_metrics({"m": [s]}, intersect=False)["m"]["abs_rel"])


def reprojection_errors(renders: ViewRenders, ev: EvalScene) -> list[tuple[Tensor, ve.ReprojectionErrors]]:
    """Per reprojection pair of ``ev``: the target keypoints (M, 2) and the errors of the shared tracks."""
    out = []
    for a, b in ev.pairs:
        _, uv_a, uv_b = ve.shared_observations(
            ev.track_point, ev.track_image, ev.track_xy, ev.indices[a], ev.indices[b]
        )
        err = ve.track_reprojection_error(
            uv_a,
            uv_b,
            renders.depth[a : a + 1],
            ev.K[a],
            ev.w2c[a],
            ev.K[b],
            ev.w2c[b],
            alpha_src=renders.alpha[a : a + 1],
        )
        out.append((uv_b, err))
    return out


def _pooled_reprojection(errs: Sequence[tuple[Tensor, ve.ReprojectionErrors]]) -> dict[str, float]:
    if not errs:
        return {f"reproj_{k}": math.nan for k in REPROJ_KEYS}
    pooled = ve.ReprojectionErrors(
        torch.cat([e.error for _, e in errs]),
        torch.cat([e.valid for _, e in errs]),
        torch.cat([e.uv_pred for _, e in errs]),
    )
    s = ve.reprojection_summary(pooled)
    return {
        **{f"reproj_{k}": s[k] for k in REPROJ_KEYS},
        "reproj_valid": s["num_valid"],
        "reproj_tracks": s["num_tracks"],
    }


def evaluate_methods(
    renders: Mapping[str, ViewRenders],
    ev: EvalScene,
    *,
    baseline: str | None = None,
    lpips_model: Any = None,
    lpips_reason: str | None = None,
) -> dict[str, dict[str, Any]]:
    """The metrics of several methods on the same views, with appendix C's intersection across them.

    Args:
        renders: ``{method: ViewRenders}`` of the views of ``ev``, all at ``ev``'s resolution.
        ev: the evaluated views.
        baseline: the method Geo. Avg is measured against (``None``: no Geo. Avg).
        lpips_model: an LPIPS model or None; lpips_reason: why there is none.

    Returns:
        ``{method: {"psnr", "ssim", "lpips", "lpips_unavailable", abs_rel .. delta3, "num_points",
        ["geo_avg", "geo_avg_excluded"], "reproj_mean", "reproj_median", "reproj_p90", "reproj_rmse",
        "reproj_pairs": [...], ["dense": {...}]}}``.

    Raises:
        ConfigError: no methods, or ``baseline`` is not one of them.
    """
    if not renders:
        raise ConfigError("evaluate_methods: expected at least one method's renders, got none.")
    if baseline is not None and baseline not in renders:
        raise ConfigError(
            f"evaluate_methods: baseline {baseline!r} is not one of the methods {sorted(renders)}.",
            expected=sorted(renders),
            actual=baseline,
        )
    names = list(renders)
    out: dict[str, dict[str, Any]] = {
        n: dict(
            ve.rendering_metrics(
                renders[n].rgb, ev.images, lpips_model=lpips_model, lpips_unavailable_reason=lpips_reason
            )
        )
        for n in names
    }
    sparse = {
        n: [
            ve.sample_sparse_depth(
                ev.points, ev.K, ev.w2c, renders[n].depth, renders[n].alpha, visible=ev.visible
            )
        ]
        for n in names
    }
    depth = ve.pooled_depth_metrics(sparse)
    per_view = _per_view_depth({n: v[0] for n, v in sparse.items()}, ev.names)
    if baseline is not None:
        for n in names:
            g = ve.geo_avg(depth[n], depth[baseline])
            depth[n] = {**depth[n], "geo_avg": g.value, "geo_avg_excluded": list(g.excluded)}
    dense = None
    if ev.depth_gt is not None:
        dense = ve.pooled_depth_metrics(
            {n: [ve.dense_depth_samples(ev.depth_gt, renders[n].depth, renders[n].alpha)] for n in names},
            keep_fraction=1.0,
        )
        if baseline is not None:
            for n in names:
                dense[n] = {**dense[n], "geo_avg": ve.geo_avg(dense[n], dense[baseline]).value}
    for n in names:
        errs = reprojection_errors(renders[n], ev)
        out[n].update(depth[n])
        out[n].update(_pooled_reprojection(errs))
        out[n]["reproj_pairs"] = [
            {"source": ev.names[a], "target": ev.names[b], **ve.reprojection_summary(e)}
            for (a, b), (_, e) in zip(ev.pairs, errs, strict=True)
        ]
        out[n]["visibility"] = "tracks"
        out[n]["per_view"] = per_view[n]
        if dense is not None:
            out[n]["dense"] = dense[n]
    return out


def _per_view_depth(samples: Mapping[str, ve.DepthSamples], names: Sequence[str]) -> dict[str, list[dict]]:
    """Per test view, the sparse-depth metrics of each method on the points the pooled metrics keep there
    (intersection across methods, nearest 85 % of that view): where a method gains or loses."""
    common = ve.intersect_valid(list(samples.values()))
    out: dict[str, list[dict]] = {}
    for n, s in samples.items():
        kept = ve.keep_nearest(s.reference, common)
        out[n] = [
            {"view": names[v], **ve.depth_errors(s.reference[v][kept[v]], s.prediction[v][kept[v]])}
            for v in range(len(names))
        ]
    return out


def write_reprojection_maps(
    renders: Mapping[str, ViewRenders],
    ev: EvalScene,
    out_dir: Path,
    *,
    vmax: float | None = None,
    pair: int | None = None,
) -> tuple[float, dict[str, list[Path]]]:
    """Heat maps of the track reprojection errors, one shared colour scale for all methods and pairs.

    Args:
        renders: ``{method: ViewRenders}``.
        ev: the evaluated views.
        out_dir: folder for ``reproj_<method>_<source stem>_to_<target stem>.png`` (drawn on the target).
        vmax: the colour-scale maximum in pixels (default: 95th percentile of all methods' valid errors).
        pair: only this pair index (default: every pair).

    Returns:
        ``(vmax, {method: [paths]})``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    errs = {n: reprojection_errors(r, ev) for n, r in renders.items()}
    if vmax is None:
        vmax = ve.shared_error_scale([e for es in errs.values() for _, e in es])
    chosen = range(len(ev.pairs)) if pair is None else [pair]
    paths: dict[str, list[Path]] = {}
    for n, es in errs.items():
        paths[n] = []
        for k in chosen:
            uv_b, e = es[k]
            a, b = ev.pairs[k]
            img = ve.reprojection_heatmap(uv_b, e.error, e.valid, vmax=vmax, image=ev.images[b])
            p = out_dir / f"reproj_{slug(n)}_{Path(ev.names[a]).stem}_to_{Path(ev.names[b]).stem}.png"
            ve.save_png(p, img)
            paths[n].append(p)
    return float(vmax), paths


def slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
