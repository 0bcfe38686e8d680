"""``run_bench``: methods x view settings x seeds on one scene, joint evaluation, aggregation over seeds.

Per view setting and seed, all methods are evaluated **together** (:func:`~..evaluate.methods.evaluate_methods`: the
intersection of valid SfM points across every compared method, appendix C), Geo. Avg against the named
baseline, and for every V2G method Geo. Avg against its own no-V2G counterpart (same restorer and artefacts).
Figures are then aggregated over seeds as mean and sample standard deviation (``spread``; 0 with one seed and
shown without ``±``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

import v2g.eval as ve
from v2g.errors import ConfigError

from ..config import PipelineConfig
from ..evaluate.fscore import fscore_cells, fscore_reference, reference_summary
from ..evaluate.methods import evaluate_methods, slug
from ..evaluate.views import EvalScene
from ..session import load_scene, make_device, make_renderer_for, make_restorer_for
from .methods import MethodSpec
from .runner import Progress, RunResult, identity_checks, run_method, stderr_progress

__all__ = ["BenchSettings", "aggregate", "run_bench"]

SUMMARY_KEYS = (
    "psnr",
    "ssim",
    "lpips",
    *ve.DEPTH_METRICS,
    "geo_avg",
    "ms_per_step",
    "reproj_mean",
    "num_points",
    "fscore_gaussians",
    "fscore_surface",
)


@dataclass
class BenchSettings:
    """Everything a bench needs.

    Attributes:
        data: the scene folder (COLMAP layout; the demo scene by default in the CLI).
        out: the report folder (runs live under ``out/runs``).
        methods: the compared methods, in table order.
        views: training-view settings.
        seeds: the seeds (every figure is reported over them).
        base_config: the shared pipeline configuration (default: the pipeline's defaults).
        degrade: the level of the methods' artefact families.
        downscale: image downscale factor of the scene.
        baseline: the method Geo. Avg is measured against in the main table (default: ``3dgs`` when compared,
            else the first method).
        eval_every: test-view evaluation interval for the curves (0: a tenth of the run).
        device: ``cpu`` or ``cuda``.
        lpips_backbone, lpips_linear, lpips_net: local LPIPS weights (else LPIPS is reported unavailable).
        tau: the F-score threshold in dataset units (None: :func:`~..evaluate.fscore.default_tau`).
        gt_points: F-score reference points file (None: the scene's ``depth_gt``, else no F-scores).
        fscore: compute the F-scores at all.
        fscore_icp: their alignment refinement (:data:`~..evaluate.fscore.ICP_MODES`).
        progress: a line printer (None: silent).
        report_only: build the report from the finished runs only (see :func:`~.runner.run_method`).
    """

    data: Path
    out: Path
    methods: list[MethodSpec]
    views: list[int] = field(default_factory=lambda: [3])
    seeds: list[int] = field(default_factory=lambda: [0])
    base_config: PipelineConfig = field(default_factory=PipelineConfig)
    degrade: float = 0.5
    downscale: float = 2.0
    baseline: str | None = None
    eval_every: int = 0
    device: str = "cpu"
    lpips_backbone: str | None = None
    lpips_linear: str | None = None
    lpips_net: str = "alex"
    tau: float | None = None
    gt_points: Path | None = None
    fscore: bool = True
    fscore_icp: str = "auto"
    progress: Progress | None = stderr_progress
    report_only: bool = False

    def resolved_baseline(self) -> str:
        names = [m.name for m in self.methods]
        if self.baseline is not None:
            if self.baseline not in names:
                raise ConfigError(
                    f"--baseline: {self.baseline!r} is not one of the methods {names}.",
                    expected=names,
                    actual=self.baseline,
                )
            return self.baseline
        return "3dgs" if "3dgs" in names else names[0]


def _restorer_factory(scene: Any) -> Any:
    return lambda name: make_restorer_for(name, None, scene)


def run_bench(settings: BenchSettings) -> dict[str, Any]:
    """Run and evaluate every method, view setting and seed; returns the aggregated results (see
    :func:`aggregate`) with the per-run results under ``"runs"`` and the per-seed evaluations under
    ``"per_seed"``. Writes nothing but the run folders (the report is :func:`~.report.write_report`).

    Raises:
        ConfigError: no methods, a bad baseline, or a scene/split error (from the data layer).
    """
    if not settings.methods:
        raise ConfigError("bench: expected at least one method, got none.")
    names = [m.name for m in settings.methods]
    if len(set(names)) != len(names):
        raise ConfigError(f"bench: methods must be distinct, got {names}.", actual=names)
    baseline = settings.resolved_baseline()
    device = make_device(settings.device)
    renderer = make_renderer_for(device)
    lp, reason = ve.load_lpips_or_reason(settings.lpips_backbone, settings.lpips_linear, settings.lpips_net)
    runs: dict[tuple[int, int, str], RunResult] = {}
    per_seed: dict[tuple[int, int], dict[str, Any]] = {}
    scenes: dict[int, dict[str, Any]] = {}
    start = time.perf_counter()
    for views in settings.views:
        scene, split = load_scene(Path(settings.data), views, settings.downscale)
        ev = EvalScene.from_scene(scene, split.test)
        scenes[views] = {
            "ev": ev,
            "train_names": [scene.names[i] for i in split.train],
            "test_names": ev.names,
            "height": scene.height,
            "width": scene.width,
        }
        reference = (
            fscore_reference(scene, gt_points=settings.gt_points, tau=settings.tau, icp=settings.fscore_icp)
            if settings.fscore
            else "not computed (--no-fscore)"
        )
        scenes[views]["fscore_reference"] = reference
        make = _restorer_factory(scene)
        for name in dict.fromkeys(m.restorer for m in settings.methods if m.restorer is not None):
            make(
                name
            )  # fail before any training when a restorer cannot be built (e.g. no oracle for the scene)
        total = settings.base_config.total_iterations
        every = settings.eval_every if settings.eval_every > 0 else max(1, total // 10)
        for seed in settings.seeds:
            for k, spec in enumerate(settings.methods):
                tag = (
                    f"[bench {Path(settings.data).name} {views} views seed {seed}] "
                    f"method {k + 1}/{len(settings.methods)} {spec.label}:"
                )
                runs[(views, seed, spec.name)] = run_method(
                    spec,
                    scene,
                    split.train,
                    ev,
                    split.test,
                    settings.base_config,
                    seed,
                    settings.out / "runs" / f"{views}views" / f"seed{seed}" / slug(spec.name),
                    make_restorer=make,
                    degrade_level=settings.degrade,
                    renderer=renderer,
                    device=device,
                    eval_every=every,
                    progress=settings.progress,
                    tag=tag,
                    report_only=settings.report_only,
                    fscore_reference=None if isinstance(reference, str) else reference,
                    downscale=settings.downscale,
                )
            group = [runs[(views, seed, n)] for n in names]
            metrics = evaluate_methods(
                {r.method: r.renders for r in group},
                ev,
                baseline=baseline,
                lpips_model=lp,
                lpips_reason=reason,
            )
            for r in group:
                metrics[r.method]["ms_per_step"] = r.ms_per_step
                metrics[r.method].update(fscore_cells(r.fscore))
                metrics[r.method]["fscore"] = r.fscore
            per_seed[(views, seed)] = {
                "metrics": metrics,
                "vs_no_v2g": _vs_counterparts(settings.methods, metrics),
                "identical": identity_checks(group),
            }
    result = aggregate(settings, runs, per_seed)
    result["scenes"] = {
        v: {
            **{k: s[k] for k in ("train_names", "test_names", "height", "width")},
            "fscore_reference": reference_summary(s["fscore_reference"]),
        }
        for v, s in scenes.items()
    }
    result["_eval_scenes"] = {v: s["ev"] for v, s in scenes.items()}
    result["lpips_unavailable"] = reason
    result["seconds"] = time.perf_counter() - start
    return result


def _vs_counterparts(methods: Sequence[MethodSpec], metrics: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """For each V2G method whose no-V2G counterpart was run: Geo. Avg (sparse, and dense when present) of V2G
    against it, per-metric improvements, and the PSNR and ms/step differences."""
    out: dict[str, Any] = {}
    names = {m.name for m in methods}
    for m in methods:
        c = m.counterpart()
        if c is None or c.name not in names:
            continue
        a, b = metrics[m.name], metrics[c.name]
        g = ve.geo_avg(a, b)
        row = {
            "baseline": c.name,
            "geo_avg": g.value,
            "improvements": g.improvements,
            "excluded": list(g.excluded),
            "d_psnr": a["psnr"] - b["psnr"],
            "d_ssim": a["ssim"] - b["ssim"],
            "ms_per_step": a.get("ms_per_step"),
            "ms_per_step_base": b.get("ms_per_step"),
        }
        if "dense" in a and "dense" in b:
            row["dense_geo_avg"] = ve.geo_avg(a["dense"], b["dense"]).value
        out[m.name] = row
    return out


def _mean_spread(values: Sequence[float | None]) -> tuple[float, float] | float | None:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return None
    finite = [v for v in vals if math.isfinite(v)]
    if len(finite) != len(vals):
        return float("nan")
    if len(vals) == 1:
        return vals[0]
    return float(np.mean(vals)), float(np.std(vals, ddof=1))


def aggregate(
    settings: BenchSettings,
    runs: dict[tuple[int, int, str], RunResult],
    per_seed: dict[tuple[int, int], dict[str, Any]],
) -> dict[str, Any]:
    """Mean and spread over seeds of every table figure, V2G-vs-counterpart rows, V2G and teacher statistics.

    Returns:
        ``{"table": {views: {method: {key: mean or (mean, std)}}}, "vs_no_v2g": {views: {method: {...}}},
        "dense": {views: {method: {...}}}, "v2g_stats": ..., "teacher": ..., "curves": {views: {method:
        [[step, psnr, abs_rel] ...] (mean over seeds)}}, "identical": {views: {seed: checks}}, "baseline",
        "methods", "labels", "seeds", "views", "runs", "per_seed"}``.
    """
    names = [m.name for m in settings.methods]
    out: dict[str, Any] = {
        "baseline": settings.resolved_baseline(),
        "methods": names,
        "labels": {m.name: m.label for m in settings.methods},
        "oracle": {m.name: m.oracle for m in settings.methods},
        "seeds": list(settings.seeds),
        "views": list(settings.views),
        "table": {},
        "dense": {},
        "vs_no_v2g": {},
        "v2g_stats": {},
        "teacher": {},
        "curves": {},
        "identical": {},
        "machine": _machine(),
    }
    for views in settings.views:
        seeds = settings.seeds
        ms = {s: per_seed[(views, s)]["metrics"] for s in seeds}
        out["table"][views] = {
            n: {k: _mean_spread([ms[s][n].get(k) for s in seeds]) for k in SUMMARY_KEYS} for n in names
        }
        if all("dense" in ms[s][n] for s in seeds for n in names):
            out["dense"][views] = {
                n: {
                    k: _mean_spread([ms[s][n]["dense"].get(k) for s in seeds])
                    for k in (*ve.DEPTH_METRICS, "geo_avg", "num_points")
                }
                for n in names
            }
        vs = {s: per_seed[(views, s)]["vs_no_v2g"] for s in seeds}
        out["vs_no_v2g"][views] = {
            n: {
                "baseline": vs[seeds[0]][n]["baseline"],
                **{
                    k: _mean_spread([vs[s][n].get(k) for s in seeds])
                    for k in (
                        "geo_avg",
                        "dense_geo_avg",
                        "d_psnr",
                        "d_ssim",
                        "ms_per_step",
                        "ms_per_step_base",
                    )
                },
                "improvements": {
                    k: _mean_spread([vs[s][n]["improvements"][k] for s in seeds]) for k in ve.DEPTH_METRICS
                },
            }
            for n in vs[seeds[0]]
        }
        stat_keys = (
            "mean_share",
            "cap_bind_rate",
            "mean_valid_fraction",
            "mean_raw_loss",
            "final_weight",
            "active",
        )
        out["v2g_stats"][views] = {
            n: {k: _mean_spread([runs[(views, s, n)].v2g.get(k) for s in seeds]) for k in stat_keys}
            for n in names
            if runs[(views, seeds[0], n)].v2g
        }
        out["teacher"][views] = {
            n: {
                k: _mean_spread([runs[(views, s, n)].teacher.get(k) for s in seeds])
                for k in ("teacher_epe", "teacher_bad1", "student_epe", "gt_flow_mean")
            }
            for n in names
            if runs[(views, seeds[0], n)].teacher
        }
        out["curves"][views] = {n: _mean_curve([runs[(views, s, n)].curve for s in seeds]) for n in names}
        out["identical"][views] = {s: per_seed[(views, s)]["identical"] for s in seeds}
    out["runs"] = {
        f"{v}/{s}/{n}": {
            "ms_per_step": r.ms_per_step,
            "seconds": r.seconds,
            "restore_seconds": r.restore_seconds,
            "steps": r.steps,
            "v2g": r.v2g,
            "teacher": r.teacher,
            "fingerprint": r.fingerprint,
            "gaussians": r.gaussians,
            "load": r.load,
            "curve": r.curve,
        }
        for (v, s, n), r in runs.items()
    }
    out["per_seed"] = {f"{v}/{s}": p for (v, s), p in per_seed.items()}
    out["per_view"] = {
        v: {n: per_seed[(v, settings.seeds[0])]["metrics"][n]["per_view"] for n in names}
        for v in settings.views
    }
    out["_runs"] = runs
    return out


def _mean_curve(curves: Sequence[list[dict[str, float]]]) -> list[list[float]]:
    steps = [c["step"] for c in curves[0]]
    return [
        [
            float(st),
            float(np.mean([c[i]["psnr"] for c in curves])),
            float(np.mean([c[i]["abs_rel"] for c in curves])),
        ]
        for i, st in enumerate(steps)
    ]


def _machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }


def to_json(result: dict[str, Any]) -> str:
    """The JSON form of :func:`run_bench`'s result (private ``_`` keys dropped, tuples as lists)."""
    clean = {k: v for k, v in result.items() if not k.startswith("_")}
    return json.dumps(clean, indent=1, default=lambda x: x.item() if hasattr(x, "item") else str(x))
