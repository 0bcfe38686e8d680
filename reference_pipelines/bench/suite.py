"""``run_bench``: methods x view settings x seeds on one scene, joint evaluation, aggregation over seeds.

Per view setting and seed, all methods are evaluated **together** (:func:`~..evaluate.methods.evaluate_methods`: the
intersection of valid SfM points across every compared method, appendix C), Geo. Avg against the named
baseline, and for every V2G method Geo. Avg against its own no-V2G counterpart (same restorer and artefacts).
Figures are then aggregated over seeds as mean and sample standard deviation (``spread``; 0 with one seed and
shown without ``±``).
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

import v2g.eval as ve
from v2g.errors import ConfigError

from ..config import PipelineConfig
from ..evaluate.fscore import fscore_cells, reference_summary
from ..evaluate.methods import evaluate_methods, slug
from .aggregate import aggregate_scenes
from .aggregate import mean_spread as _mean_spread
from .executors import Executor, LocalExecutor, run_jobs
from .jobs import BenchJob, SceneContext, SceneSetup, restorer_factory, run_job
from .methods import MethodSpec
from .runner import TRUST_STAT_KEYS, Progress, RunResult, identity_checks, load_cached, stderr_progress
from .scene_list import BenchScene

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
        scenes: several scenes (:class:`~.scene_list.BenchScene`, each with optional per-scene options); empty:
            the one scene ``data``. With more than one, each scene's runs and report live in
            ``out/scenes/<label>`` and ``out`` holds the aggregate.
        threads: torch CPU threads of each job's process (None: leave as is; the local pool divides the CPUs).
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
    scenes: list[BenchScene] = field(default_factory=list)
    threads: int | None = None

    def scene_list(self) -> list[BenchScene]:
        """The bench's scenes: :attr:`scenes`, or ``data`` alone."""
        return list(self.scenes) if self.scenes else [BenchScene(Path(self.data).name, Path(self.data))]

    def for_scene(self, scene: BenchScene) -> BenchSettings:
        """The settings of one scene: its folder, its options over the bench's, and its report folder
        (``out/scenes/<label>`` when the bench has several scenes, else ``out``)."""
        multi = len(self.scene_list()) > 1
        return replace(
            self,
            data=scene.data,
            out=self.out / "scenes" / scene.label if multi else self.out,
            views=list(scene.views) if scene.views else list(self.views),
            downscale=scene.downscale if scene.downscale is not None else self.downscale,
            gt_points=scene.gt_points if scene.gt_points is not None else self.gt_points,
            tau=scene.tau if scene.tau is not None else self.tau,
            scenes=[],
        )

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


def _check_methods(settings: BenchSettings) -> str:
    if not settings.methods:
        raise ConfigError("bench: expected at least one method, got none.")
    names = [m.name for m in settings.methods]
    if len(set(names)) != len(names):
        raise ConfigError(f"bench: methods must be distinct, got {names}.", actual=names)
    return settings.resolved_baseline()


def run_bench(
    settings: BenchSettings, executor: Executor | None = None, *, retries: int = 2, per_task: int = 1
) -> dict[str, Any]:
    """Run and evaluate every scene, method, view setting and seed; returns the aggregated results.

    Every (scene, views, seed, method) is a job (:mod:`.jobs`) cached in its run folder; only the jobs without a
    finished run go to ``executor`` (default: :class:`~.executors.LocalExecutor`, this process), which may run
    them anywhere (``retries``, ``per_task``: :func:`~.executors.run_jobs`). Then the runs are evaluated per scene, view setting and seed, together (appendix C).

    With one scene the result is that scene's (see :func:`aggregate`) with the per-run results under
    ``"runs"`` and the per-seed evaluations under ``"per_seed"``; with several it is
    :func:`~.aggregate.aggregate_scenes` of the per-scene results. With ``report_only`` nothing trains: the
    groups (scene, views, seed) whose methods have all finished are reported, the others are listed under
    ``"pending"``. Writes nothing but the run folders (the report is :func:`~.report.write_report`).

    Raises:
        ConfigError: no methods, a bad baseline, a scene/split error (from the data layer), or with
            ``report_only`` no finished group at all.
        BenchJobsFailed: some jobs failed after ``retries`` resubmissions (the finished ones are kept).
    """
    baseline = _check_methods(settings)
    start = time.perf_counter()
    entries = settings.scene_list()
    per_settings = {e.label: settings.for_scene(e) for e in entries}
    total = settings.base_config.total_iterations
    every = settings.eval_every if settings.eval_every > 0 else max(1, total // 10)
    contexts: dict[tuple[str, int], SceneContext] = {}
    runs: dict[tuple[str, int, int, str], RunResult] = {}
    jobs: list[BenchJob] = []
    missing: list[Path] = []
    for e in entries:
        s = per_settings[e.label]
        for views in s.views:
            setup = SceneSetup(
                e.label, s.data, views, s.downscale, s.gt_points, s.tau, s.fscore, s.fscore_icp
            )
            contexts[(e.label, views)] = ctx = setup.load()
            make = restorer_factory(ctx.scene)
            for name in dict.fromkeys(m.restorer for m in s.methods if m.restorer is not None):
                make(name)  # fail before any training when a restorer cannot be built (e.g. no oracle)
            for seed in s.seeds:
                for spec in s.methods:
                    job = _job(s, ctx, seed, spec, every)
                    found = load_cached(job.out_dir, job.key, report_only=s.report_only)
                    if found is not None:
                        runs[(e.label, views, seed, spec.name)] = found[0]
                        if s.progress:
                            where = (
                                f"cached ({job.out_dir})"
                                if found[1]
                                else f"reused from {job.out_dir / 'result.pt'}"
                            )
                            s.progress(f"[bench {job.label}] {where}{found[2]}")
                    elif s.report_only:
                        missing.append(job.out_dir / "result.pt")
                    else:
                        jobs.append(job)
    if jobs:
        ex = executor or LocalExecutor()
        run_jobs(ex, run_job, jobs, retries=retries, per_task=per_task, progress=settings.progress)
        for j in jobs:
            found = load_cached(j.out_dir, j.key)
            if found is None:
                raise ConfigError(
                    f"bench job {j.label} finished without a result at {j.out_dir / 'result.pt'}."
                )
            runs[(j.setup.label, j.setup.views, j.seed, j.method.name)] = found[0]
    lp, reason = ve.load_lpips_or_reason(settings.lpips_backbone, settings.lpips_linear, settings.lpips_net)
    results, pending = {}, []
    for e in entries:
        s = per_settings[e.label]
        scene_runs = {(v, sd, n): r for (lab, v, sd, n), r in runs.items() if lab == e.label}
        res, left = _scene_result(s, contexts, e.label, scene_runs, baseline, lp, reason)
        pending += [f"{e.label}/{p}" for p in left]
        if res is not None:
            results[e.label] = res
    if not results:
        raise ConfigError(
            f"--report-only: no finished run at {missing[0] if missing else settings.out}; run the bench without "
            "--report-only first."
        )
    seconds = time.perf_counter() - start
    if len(entries) == 1:
        result = results[entries[0].label]
        result["seconds"], result["pending"] = seconds, pending
        return result
    multi = aggregate_scenes(settings, results, baseline)
    multi["seconds"], multi["pending"] = seconds, pending
    return multi


def _job(s: BenchSettings, ctx: SceneContext, seed: int, spec: MethodSpec, every: int) -> BenchJob:
    """The job of one run of one scene's settings ``s``; its folder ``out/runs/<V>views/seed<S>/<method>``."""
    views = ctx.setup.views
    return BenchJob(
        setup=ctx.setup,
        seed=seed,
        method=spec,
        base_config=s.base_config.to_dict(),
        degrade=s.degrade,
        eval_every=every,
        device=s.device,
        out_dir=s.out / "runs" / f"{views}views" / f"seed{seed}" / slug(spec.name),
        key=ctx.key(spec, seed, s.base_config, s.degrade, every),
        threads=s.threads,
        verbose=s.progress is not None,
    )


def _scene_result(
    s: BenchSettings,
    contexts: dict[tuple[str, int], SceneContext],
    label: str,
    runs: dict[tuple[int, int, str], RunResult],
    baseline: str,
    lp: Any,
    reason: str | None,
) -> tuple[dict[str, Any] | None, list[str]]:
    """One scene's evaluation of the groups (views, seed) whose methods all finished, and the others' names."""
    names = [m.name for m in s.methods]
    per_seed: dict[tuple[int, int], dict[str, Any]] = {}
    pending = []
    for views in s.views:
        ev = contexts[(label, views)].ev
        for seed in s.seeds:
            if any((views, seed, n) not in runs for n in names):
                pending.append(f"{views}views/seed{seed}")
                continue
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
                "vs_no_v2g": _vs_counterparts(s.methods, metrics),
                "identical": identity_checks(group),
            }
    done_views = [v for v in s.views if any((v, sd) in per_seed for sd in s.seeds)]
    if not done_views:
        return None, pending
    s = replace(s, views=done_views)
    result = aggregate(s, {k: r for k, r in runs.items() if (k[0], k[1]) in per_seed}, per_seed)
    result["scenes"] = {
        v: {
            "train_names": [contexts[(label, v)].scene.names[i] for i in contexts[(label, v)].split.train],
            "test_names": contexts[(label, v)].ev.names,
            "height": contexts[(label, v)].scene.height,
            "width": contexts[(label, v)].scene.width,
            "fscore_reference": reference_summary(contexts[(label, v)].reference),
        }
        for v in done_views
    }
    result["_eval_scenes"] = {v: contexts[(label, v)].ev for v in done_views}
    result["_settings"] = s
    result["lpips_unavailable"] = reason
    result["seconds"] = sum(r.seconds for r in runs.values())  # its runs' training (a bench's: its wall time)
    return result, pending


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
        seeds = [s for s in settings.seeds if (views, s) in per_seed]  # report-only: the finished seeds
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
            *(f"mean_{k}" for k in TRUST_STAT_KEYS),
        )
        out["v2g_stats"][views] = {
            n: {k: _mean_spread([runs[(views, s, n)].v2g.get(k) for s in seeds]) for k in stat_keys}
            for n in names
            if runs[(views, seeds[0], n)].v2g
        }
        out["teacher"][views] = {
            n: {
                k: _mean_spread([runs[(views, s, n)].teacher.get(k) for s in seeds])
                for k in (
                    "teacher_epe",
                    "teacher_bad1",
                    "student_epe",
                    "gt_flow_mean",
                    "confident_fraction",
                    "confident_teacher_epe",
                    "confident_student_epe",
                    "confident_teacher_better",
                    "kept_fraction",
                    "kept_teacher_better",
                    "teacher_rule",
                )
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
    first = {v: min(sd for (w, sd) in per_seed if w == v) for v in settings.views}
    out["per_view"] = {
        v: {n: per_seed[(v, first[v])]["metrics"][n]["per_view"] for n in names} for v in settings.views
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


def _public(obj: Any) -> Any:
    """``obj`` without private (``_``) keys at any depth."""
    if isinstance(obj, dict):
        return {k: _public(v) for k, v in obj.items() if not (isinstance(k, str) and k.startswith("_"))}
    return obj


def to_json(result: dict[str, Any]) -> str:
    """The JSON form of :func:`run_bench`'s result (private ``_`` keys dropped at any depth, tuples as lists)."""
    return json.dumps(_public(result), indent=1, default=lambda x: x.item() if hasattr(x, "item") else str(x))
