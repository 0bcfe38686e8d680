"""A multi-scene bench the way the paper's tables aggregate it (appendix C and the per-scene appendix tables).

Per view setting:

- **per-scene rows**: each scene's table (mean ± sample std over seeds; Geo. Avg against the baseline on that
  scene's own intersected points);
- **all scenes**: rendering metrics (PSNR, SSIM, LPIPS) and ms/step are the arithmetic mean over scenes;
  geometry is **pooled**: the intersected, nearest-85 % sparse points of every scene and test view together
  (``v2g.eval.pooled_depth_metrics`` with one entry per scene), so it is not a row-wise mean; Geo. Avg overall
  is computed from the pooled metrics. Each figure is computed per seed, then mean ± sample std over seeds;
- **V2G vs the identical pipeline without V2G**, per scene (from the scene's own evaluation) and over all
  scenes (pooled Geo. Avg, differences of the scene means).

Scenes enter a view setting's aggregate only with the seeds every one of them has finished (``--report-only``
on a partial bench). Pooling across scenes mixes their units in RMSE and SqRel exactly as the paper's pooled
tables do; the scale-free metrics (AbsRel, RMSE-log, MedianRel, the deltas) are unaffected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

import v2g.eval as ve
from v2g.eval.table import DEFAULT_COLUMNS

__all__ = ["RENDER_KEYS", "aggregate_scenes", "mean_spread", "scenes_markdown"]

RENDER_KEYS = ("psnr", "ssim", "lpips", "ms_per_step", "reproj_mean")
"""Figures averaged over scenes (the arithmetic scene mean of the paper's rendering columns)."""


def mean_spread(values: Sequence[float | None]) -> tuple[float, float] | float | None:
    """A table cell over seeds: None (no value), NaN (a non-finite value), the value (one seed) or ``(mean,
    sample std)``."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return None
    finite = [v for v in vals if math.isfinite(v)]
    if len(finite) != len(vals):
        return float("nan")
    if len(vals) == 1:
        return vals[0]
    return float(np.mean(vals)), float(np.std(vals, ddof=1))


def _scene_mean(values: Sequence[float | None]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return float(np.mean(vals)) if len(vals) == len(values) and vals else None


def _seeds(result: dict[str, Any], views: int) -> set[int]:
    return {int(k.split("/")[1]) for k in result["per_seed"] if int(k.split("/")[0]) == views}


def _overall_seed(
    results: dict[str, dict[str, Any]], labels: Sequence[str], views: int, seed: int, names: Sequence[str],
    baseline: str, counterparts: dict[str, str],
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:  # fmt: skip
    """One seed's all-scenes row per method and V2G-vs-counterpart row per V2G method."""
    metrics = {lab: results[lab]["per_seed"][f"{views}/{seed}"]["metrics"] for lab in labels}
    rows: dict[str, dict[str, Any]] = {
        n: {k: _scene_mean([metrics[lab][n].get(k) for lab in labels]) for k in RENDER_KEYS} for n in names
    }
    samples: dict[str, list[Any]] = {}
    for n in names:
        samples[n] = []
        for lab in labels:
            ev, r = results[lab]["_eval_scenes"][views], results[lab]["_runs"][(views, seed, n)].renders
            samples[n].append(
                ve.sample_sparse_depth(ev.points, ev.K, ev.w2c, r.depth, r.alpha, visible=ev.visible)
            )
    pooled = ve.pooled_depth_metrics(samples)  # intersection per scene, nearest 85 % per view, pooled
    for n in names:
        rows[n].update(pooled[n])
        rows[n]["geo_avg"] = ve.geo_avg(pooled[n], pooled[baseline]).value
    vs = {}
    for m, c in counterparts.items():
        g = ve.geo_avg(pooled[m], pooled[c])
        vs[m] = {
            "baseline": c,
            "geo_avg": g.value,
            "improvements": g.improvements,
            "d_psnr": rows[m]["psnr"] - rows[c]["psnr"],
            "d_ssim": rows[m]["ssim"] - rows[c]["ssim"],
        }
    return rows, vs


def aggregate_scenes(settings: Any, results: dict[str, dict[str, Any]], baseline: str) -> dict[str, Any]:
    """Aggregate the per-scene results of :func:`~.suite.run_bench` (module docstring).

    Args:
        settings: the bench's :class:`~.suite.BenchSettings`.
        results: ``{scene label: that scene's result}`` in table order (scenes without a finished group left
            out).
        baseline: the main table's Geo. Avg baseline.

    Returns:
        ``{"multi_scene": True, "scenes": [labels], "scene_data": {label: folder}, "baseline", "methods",
        "labels", "oracle", "views", "by_views": {views: {"scenes": [labels], "seeds": [...], "per_scene":
        {label: {method: row}}, "overall": {method: row}, "vs_no_v2g": {label or "all scenes": {method:
        row}}}}, "machine", "lpips_unavailable", "_per_scene": results}``; rows as in :func:`~.suite.aggregate`
        (mean or (mean, std) over seeds).
    """
    first = next(iter(results.values()))
    names, methods = first["methods"], settings.methods
    counterparts = {
        m.name: m.counterpart().name
        for m in methods
        if m.counterpart() is not None and m.counterpart().name in names
    }
    views_all = list(dict.fromkeys(v for r in results.values() for v in r["views"]))
    by_views: dict[int, dict[str, Any]] = {}
    for views in views_all:
        labels = [lab for lab, r in results.items() if views in r["table"]]
        seeds = sorted(set.intersection(*(_seeds(results[lab], views) for lab in labels)))
        per = [_overall_seed(results, labels, views, s, names, baseline, counterparts) for s in seeds]
        keys = list(dict.fromkeys(k for rows, _ in per for row in rows.values() for k in row))
        overall = {n: {k: mean_spread([rows[n].get(k) for rows, _ in per]) for k in keys} for n in names}
        vs_all = {
            m: {
                "baseline": c,
                **{k: mean_spread([vs[m][k] for _, vs in per]) for k in ("geo_avg", "d_psnr", "d_ssim")},
                "improvements": {
                    k: mean_spread([vs[m]["improvements"][k] for _, vs in per]) for k in ve.DEPTH_METRICS
                },
            }
            for m, c in counterparts.items()
        }
        by_views[views] = {
            "scenes": labels,
            "seeds": seeds,
            "per_scene": {lab: results[lab]["table"][views] for lab in labels},
            "overall": overall,
            "vs_no_v2g": {**{lab: results[lab]["vs_no_v2g"][views] for lab in labels}, "all scenes": vs_all},
        }
    return {
        "multi_scene": True,
        "scenes": list(results),
        "scene_data": {lab: str(results[lab]["_settings"].data) for lab in results},
        "baseline": baseline,
        "methods": names,
        "labels": first["labels"],
        "oracle": first["oracle"],
        "views": views_all,
        "by_views": by_views,
        "machine": first["machine"],
        "lpips_unavailable": first.get("lpips_unavailable"),
        "_per_scene": results,
    }


_VS_CELLS = (("geo_avg", "geo_avg"), ("psnr", "d_psnr"), ("d_ssim", "d_ssim"))  # (format of, field)


def scenes_markdown(result: dict[str, Any]) -> str:
    """The aggregate's Markdown: per view setting the per-scene rows, the all-scenes row per method and V2G vs
    its no-V2G counterpart per scene and over all scenes; links to each scene's own report."""
    lab = result["labels"]
    lines = [
        f"# bi-flowgs bench: {len(result['scenes'])} scenes",
        "",
        "Scenes: " + ", ".join(f"`{s}` ({result['scene_data'][s]})" for s in result["scenes"]) + ".",
        "",
        (
            "Per-scene rows: mean ± sample std over seeds, Geo. Avg against "
            f"**{result['baseline']}** on the scene's own intersected SfM points. All scenes: PSNR, SSIM, LPIPS and "
            "ms/step are arithmetic scene means; the depth metrics pool the intersected, nearest-85 % points of every "
            "scene and test view (not a row-wise mean), Geo. Avg from the pooled metrics; each per seed, then mean ± "
            "sample std over seeds. Methods on `oracle` use ground-truth frames (an upper bound)."
        ),
    ]
    if result.get("lpips_unavailable"):
        lines += ["", f"LPIPS n/a: {result['lpips_unavailable']}."]
    if result.get("pending"):
        lines += ["", f"Not finished (left out): {', '.join(result['pending'])}."]
    columns = [*DEFAULT_COLUMNS, "num_points"]
    for views, agg in result["by_views"].items():
        lines += ["", f"## {views} views", "", f"Scenes {agg['scenes']}, seeds {agg['seeds']}.", ""]
        rows = {f"{s} · {lab[n]}": row for s, t in agg["per_scene"].items() for n, row in t.items()}
        lines += [
            "### Per scene",
            "",
            ve.metrics_table(rows, columns, bold_best=False, method_header="Scene · method"),
        ]
        overall = {lab[n]: row for n, row in agg["overall"].items()}
        lines += ["### All scenes", "", ve.metrics_table(overall, columns)]
        lines += ["### V2G vs the identical pipeline without V2G", ""]
        header = ["Scene", "V2G method", "vs (no V2G)", "Geo. Avg", "ΔPSNR dB", "ΔSSIM"]
        table = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * 2 + [":-:"] * 4) + "|"]
        for scene, vs in agg["vs_no_v2g"].items():
            for m, r in vs.items():
                cells = [scene, lab[m], r["baseline"], *(ve.format_cell(k, r[f]) for k, f in _VS_CELLS)]
                table.append("| " + " | ".join(cells) + " |")
        lines += (table if len(table) > 2 else ["_No V2G method with its no-V2G counterpart was run._"]) + [
            ""
        ]
    lines += ["## Per-scene reports", ""]
    lines += [f"- [{s}](scenes/{s}/report.md)" for s in result["scenes"]]
    return "\n".join(lines) + "\n"
