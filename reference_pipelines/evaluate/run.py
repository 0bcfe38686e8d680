"""``bi-flowgs eval`` on one run folder: ``metrics.json``, ``metrics.md``, renders, colour-mapped depth, depth-error
maps and ground-truth copies (:mod:`..viz.views`; in ``renders/``) and reprojection heat maps."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

import v2g.eval as ve

from ..restorers.oracle import oracle_scale
from ..runs import RunFolder
from ..viz.views import write_view_pictures
from .fscore import FScoreReference, centres_fscore, gt_points_from_depth, read_points
from .methods import EVAL_COLUMNS, evaluate_methods, write_reprojection_maps
from .views import EvalScene, render_views

__all__ = ["evaluate_run"]


def evaluate_run(
    run_dir: str | Path,
    data: str | Path | None = None,
    *,
    out: str | Path | None = None,
    device: str = "cpu",
    lpips_backbone: str | None = None,
    lpips_linear: str | None = None,
    lpips_net: str = "alex",
    tau: float | None = None,
    gt_points: str | Path | None = None,
) -> dict[str, Any]:
    """Evaluate a run folder on its test split: writes ``metrics.json``, ``metrics.md``, renders, heat maps.

    Args:
        run_dir: a run folder (:mod:`..runs`; written by ``bi-flowgs train`` or the bench).
        data: the scene folder it was trained on (None: the one its ``config.json`` records).
        out: output folder (default ``run_dir / "eval"``).
        device: ``cpu`` or ``cuda``.
        lpips_backbone, lpips_linear, lpips_net: local LPIPS weights (see :func:`v2g.eval.load_lpips`).
        tau: F-score threshold in dataset units (None: no F-score).
        gt_points: reference points for the F-score (default: from ``depth_gt``); the centres are scored by
            :func:`.fscore.centres_fscore` (the bench's), with similarity ICP (the T&T toolbox's) when open3d is
            installed.

    Returns:
        The metrics dict written to ``metrics.json``.
    """
    run = RunFolder(Path(run_dir)).load(None if data is None else Path(data), device)
    trainer, scene, split, config = run.trainer, run.scene, run.split, run.config
    out_dir = Path(out) if out is not None else Path(run_dir) / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    ev = EvalScene.from_scene(scene, split.test)
    r = render_views(trainer, scene, split.test)
    lp, reason = ve.load_lpips_or_reason(lpips_backbone, lpips_linear, lpips_net)
    name = Path(run_dir).name or "run"
    metrics = evaluate_methods({name: r}, ev, lpips_model=lp, lpips_reason=reason)[name]
    metrics.update(
        {
            "run": str(run_dir),
            "data": str(data) if data is not None else str(config["run"]["data"]),
            "test_views": ev.names,
            "train_views": config["run"]["train_names"],
            "restorer": config["run"].get("restorer"),
            "oracle": oracle_scale(str(config["run"].get("restorer"))) is not None,
            "v2g": not config["run"].get("no_v2g"),
            "depth_units": "dataset",
            "intersection": "single method (no intersection)",
        }
    )
    if tau is not None:
        gt = read_points(Path(gt_points)) if gt_points is not None else gt_points_from_depth(scene)
        source = str(gt_points) if gt_points is not None else "depth_gt"
        reference = FScoreReference(gt.double(), float(tau), source, "given", icp="similarity")
        metrics["fscore_gaussians"] = centres_fscore(trainer.model, scene, reference)
    vmax, _ = write_reprojection_maps({name: r}, ev, out_dir / "reprojection")
    metrics["reproj_vmax"] = vmax
    for k, n in enumerate(ev.names):
        write_view_pictures(
            out_dir / "renders",
            Path(n).stem,
            r.rgb[k],
            r.depth[k],
            r.alpha[k],
            gt_rgb=ev.images[k],
            gt_depth=None if ev.depth_gt is None else ev.depth_gt[k],
        )
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1, default=_json_default))
    table = ve.metrics_table({name: metrics}, [c for c in EVAL_COLUMNS if c != "geo_avg"])
    summary = (
        f"\nTest views: {', '.join(ev.names)}. Sparse depth against the SfM points each view observes "
        f"({metrics['num_points']} points, nearest 85 %), depths in dataset units. Reprojection error: "
        f"{metrics['reproj_mean']:.3f} px mean over {metrics.get('reproj_valid', 0)} tracks."
    )
    extra = [summary]
    if metrics.get("lpips") is None:
        extra.append(f"LPIPS n/a: {metrics['lpips_unavailable']}.")
    if "dense" in metrics:
        extra.append(
            "\nDense depth against depth_gt (every valid pixel):\n\n"
            + ve.metrics_table({name: metrics["dense"]}, [*ve.DEPTH_METRICS, "num_points"])
        )
    if "fscore_gaussians" in metrics:
        f = metrics["fscore_gaussians"]
        icp = "no, open3d missing" if "icp_unavailable" in f else "yes"
        extra.append(
            f"\nF-score of the Gaussian centres at tau {f['tau']:g}: P {f['precision']:.4f}, R "
            f"{f['recall']:.4f}, F {f['fscore']:.4f} (ICP: {icp})."
        )
    (out_dir / "metrics.md").write_text(f"# Evaluation of {run_dir}\n\n" + table + "\n".join(extra) + "\n")
    return metrics


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Tensor):
        return x.tolist()
    return str(x)
