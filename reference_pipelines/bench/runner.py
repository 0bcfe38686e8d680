"""The bench runner: every method x view setting x seed under identical settings, with an evaluation callback.

Identical settings, by construction and checked afterwards (:func:`identity_checks`): for one view setting and
seed every method gets the same pipeline configuration (``--no-v2g`` style: only ``loop.use_v2g`` differs;
``3dgs`` sets ``loop.rounds = 0`` and trains the same number of steps on the real views), the same seed
(initialisation, real- and pseudo-view draws, V2G pair sampler, artefacts), the same trajectories (they depend
on the training cameras only) and the same test views. The runner fingerprints what each run actually used
(test view names, trajectory poses, the per-step real/pseudo-view draws and the V2G pairs from ``log.jsonl``)
so the report can show that they agree.

Training curves: the trainer logs only training-view PSNR, so the runner drives :meth:`CoRefinement.run` in
segments (``run(stop_at=s)`` continues exactly where it stopped: the loop is bitwise the same as one call) and
evaluates the test views between segments (PSNR, and AbsRel on the method's own valid SfM points). ms/step is
the wall time of the segments without the restoration rounds (clip rendering + restorer), divided by the
steps; the evaluations are outside it.

Each run's result is cached in its folder (``result.pt``, keyed by everything that determines it), so an
interrupted bench continues where it stopped.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

import v2g
from v2g.errors import ConfigError
from v2g.reliability import TRUST_INFO_KEYS, trust_gates

from ..config import PipelineConfig
from ..data.scene import SceneData
from ..evaluate.fscore import FScoreReference, model_fscores
from ..evaluate.methods import sparse_abs_rel
from ..evaluate.views import EvalScene, ViewRenders, render_views
from ..runs import METRICS_NAME, RunFolder
from ..session import make_teacher
from .methods import V2G_PRESETS, DegradingRestorer, MethodSpec, teacher_kwargs

__all__ = [
    "Progress",
    "RunResult",
    "identity_checks",
    "load_cached",
    "run_key",
    "run_method",
    "scene_fingerprint",
    "stderr_progress",
    "teacher_diagnostics",
    "v2g_statistics",
]

Progress = Callable[[str], None]


def stderr_progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@dataclass
class RunResult:
    """What one (method, view setting, seed) run produced.

    Attributes:
        method: the spec name; views: training views; seed: the seed.
        renders: the final renders of the test views (dataset frame).
        curve: ``[{"step", "psnr", "abs_rel"}]`` on the test views during training.
        ms_per_step: training wall time per step without restoration, in ms.
        seconds: total training wall time (restoration included); restore_seconds: restoration rounds alone.
        steps: training steps.
        v2g: V2G statistics from the log (:func:`v2g_statistics`; empty without V2G).
        teacher: teacher / student flow errors against ground-truth flow (:func:`teacher_diagnostics`; empty
            when the restorer has no true depth).
        fingerprint: hashes of the test views, trajectories, view draws and V2G pairs.
        gaussians: the final number of Gaussians.
        fscore: the T&T F-scores of the final model (:func:`~..evaluate.fscore.model_fscores`; empty without a
            reference).
        pair: the maps of one V2G pair after training (:func:`.pair_figure.pair_maps`; empty without V2G).
        load: the machine's 1-minute load average before and after the training (the report flags ms/step
            measured on a busy machine); empty for runs cached by an older version.
    """

    method: str
    views: int
    seed: int
    renders: ViewRenders
    curve: list[dict[str, float]]
    ms_per_step: float
    seconds: float
    restore_seconds: float
    steps: int
    v2g: dict[str, Any] = field(default_factory=dict)
    teacher: dict[str, Any] = field(default_factory=dict)
    fingerprint: dict[str, str] = field(default_factory=dict)
    gaussians: int = 0
    fscore: dict[str, Any] = field(default_factory=dict)
    load: list[float] = field(default_factory=list)
    pair: dict[str, Any] = field(default_factory=dict)

    def to_state(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["renders"] = dict(self.renders.__dict__)
        return d

    @classmethod
    def from_state(cls, d: dict[str, Any]) -> RunResult:
        d = dict(d)
        d["renders"] = ViewRenders(**d["renders"])
        return cls(**d)


def _hash(obj: Any) -> str:
    if isinstance(obj, torch.Tensor):
        data = obj.detach().cpu().double().numpy().tobytes()
    else:
        data = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha1(data).hexdigest()[:16]


def method_config(base: PipelineConfig, spec: MethodSpec, seed: int) -> PipelineConfig:
    """The pipeline configuration of ``spec``: ``base`` with the seed, V2G switch and (3dgs) no rounds."""
    cfg = PipelineConfig.from_dict(copy.deepcopy(base.to_dict()))
    cfg.seed = int(seed)
    cfg.loop.use_v2g = spec.use_v2g
    cfg.loop.log_every = 1  # the fingerprints need every step's draws
    cfg.loop.checkpoint_every = 0  # phase-end checkpoints only: no effect on the training itself
    if spec.kind == "3dgs":
        total = cfg.total_iterations
        cfg.loop.rounds, cfg.loop.iterations_initial = 0, total
    cfg.validate()
    return cfg


def flow_teacher(spec: MethodSpec) -> v2g.DISTeacher:
    """The flow teacher of ``spec``'s V2G term: :class:`v2g.DISTeacher` with the ``@dis_...`` options."""
    return make_teacher(**teacher_kwargs(spec))


def v2g_config(spec: MethodSpec, seed: int) -> v2g.V2GConfig:
    """The regularizer's config: the core defaults (or ``V2GConfig.paper()`` / ``.trust()`` / ``.ungated()`` with
    ``@paper`` / ``@trust`` / ``@ungated``), the seed, and the spec's lambda / raw-pixel / ``@FIELD=VALUE`` options."""
    kw: dict[str, Any] = {"seed": int(seed)}
    if spec.lambda_v2g is not None:
        kw["lambda_v2g"] = float(spec.lambda_v2g)
    if spec.raw_pixels:
        kw["reference_width"] = None
    preset = None
    for key, text in spec.v2g_overrides:
        if key in V2G_PRESETS:
            preset = key
            continue
        low = text.strip().lower()
        value: Any = None if low == "none" else (low == "true") if low in ("true", "false") else text
        if isinstance(value, str):
            value = int(value) if value.lstrip("-").isdigit() else float(value)
        kw[key] = value
    return getattr(v2g.V2GConfig, preset)(**kw) if preset else v2g.V2GConfig(**kw)


TRUST_STAT_KEYS = ("effective_weight", *TRUST_INFO_KEYS)
#: the ``loop`` fields of the opt-in sky at infinity (left out of a run's key while ``loop.sky`` is off)
SKY_FIELDS = ("sky", "sky_size", "sky_lr")
"""Per-step records of the trust gates (``v2g.trust_gates``) averaged over the active steps (as ``mean_<key>``)."""


def v2g_statistics(log: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Summarise the regularizer's per-step info from a run's ``log.jsonl`` records.

    Returns:
        ``{"steps", "active" (steps with a term), "skipped" ({reason: count}), "mean_share" (term / base loss
        over active steps), "cap_bind_rate" (fraction of active steps where the cap scaled the term down),
        "mean_valid_fraction", "mean_raw_loss", "final_weight", and ``mean_<k>`` of every trust-gate record k}``;
        empty without V2G records.
    """
    recs = [r["v2g"] for r in log if isinstance(r.get("v2g"), dict)]
    if not recs:
        return {}
    active = [r for r in recs if not r.get("skipped")]
    skipped: dict[str, int] = {}
    for r in recs:
        if r.get("skipped"):
            skipped[str(r["skipped"])] = skipped.get(str(r["skipped"]), 0) + 1

    def mean(key: str) -> float:
        vals = [float(r[key]) for r in active if r.get(key) is not None]
        return float(np.mean(vals)) if vals else float("nan")

    return {
        "steps": len(recs),
        "active": len(active),
        "skipped": skipped,
        "mean_share": mean("share"),
        "cap_bind_rate": float(np.mean([float(r.get("cap_scale", 1.0)) < 1.0 for r in active]))
        if active
        else 0.0,
        "mean_valid_fraction": mean("valid_fraction"),
        "mean_raw_loss": mean("raw_loss"),
        **{f"mean_{k}": mean(k) for k in TRUST_STAT_KEYS},
        "final_weight": float(active[-1].get("weight", 0.0)) if active else 0.0,
    }


@torch.no_grad()
def teacher_diagnostics(
    restorer: DegradingRestorer,
    trainer: Any,
    *,
    last_round_only: bool = True,
    teacher: Any = None,
    config: v2g.V2GConfig | None = None,
) -> dict[str, Any]:
    """Flow errors against the ground-truth flow of the restored clips (restorers with true depth only).

    For consecutive frames (stride 1) of each clip, the ground-truth flow is the flow induced by the **true**
    depth between the clip's nominal cameras (occlusions masked with the true target depth). The teacher's
    flow (DIS MEDIUM on the restored, possibly degraded, frames) and the final model's geometry-induced flow
    (its rendered depth, where alpha > 0.05) are compared with it on the ground-truth-valid pixels. Under
    ``swim`` and ``pose_drift`` the nominal cameras are what V2G uses, so this is the error of V2G's
    supervision.

    The same errors restricted to the pixels the teacher is confident about (its validity mask ``M^T`` under
    ``config``'s reliability settings, forward-backward with the reverse teacher flow) tell whether the gates
    could find evidence there: ``confident_teacher_better`` is the fraction of those pixels where the teacher's
    flow is closer to the truth than the final geometry's. The trust gates (``config``'s, evaluated once with the
    final geometry) then keep ``kept_fraction`` of them, and ``kept_teacher_better`` is that fraction again over
    what they keep, weighted by the gated weight: the gates' precision. (The infinity rule, which reads all pairs
    of a source frame at once, is not applied to these stride-1 pairs.)

    Returns:
        ``{"teacher_epe", "teacher_bad1" (fraction > 1 px), "student_epe", "gt_flow_mean" (px), "pairs",
        "confident_fraction" (of the ground-truth-valid pixels), "confident_teacher_epe",
        "confident_student_epe", "confident_teacher_better"}`` in pixels of the training resolution (a restorer
        at a larger size is measured on its own grid, divided by the scale), or ``{}`` when no clip has true
        depth.
    """
    clips = {k: c for k, c in restorer.clips.items() if c["true_depth"]}
    if last_round_only and clips:
        last = max(int(k[1:].split("c")[0]) for k in clips)
        clips = {k: c for k, c in clips.items() if int(k[1:].split("c")[0]) == last}
    if not clips:
        return {}
    teacher = teacher if teacher is not None else v2g.DISTeacher()
    config = config if config is not None else v2g.V2GConfig()
    t_err, t_bad, s_err, mags, pairs = [], [], [], [], 0
    n_valid, c_t, c_s, c_better = 0, [], [], []
    kept_n, kept_w, kept_better_w = 0, 0.0, 0.0
    for c in clips.values():
        cams, frames, depth = c["cameras"], c["frames"].float(), c["depth"].float()
        # a restorer at a larger size (oracle-2x): the errors are measured on its grid, in render pixels
        px = 1.0 / float(c.get("scale", 1.0))
        K, w2c = cams.K.float(), cams.w2c.float()
        r = trainer.render_chunked(K, w2c, cams.width, cams.height)
        a, b = torch.arange(len(frames) - 1), torch.arange(1, len(frames))
        gt, valid = v2g.geometry_induced_flow(depth[a], cams[a], cams[b], depth_dst=depth[b])
        pred = teacher(frames[a], frames[b]).float()
        back = teacher(frames[b], frames[a]).float()
        confident, conf = v2g.teacher_reliability(pred, back, **config.reliability_kwargs(cams.width))
        r_depth = r.depth.float().cpu()
        stud, stud_ok = v2g.geometry_induced_flow(r_depth[a], cams[a], cams[b])
        ok_s = valid & (r.alpha[a].cpu() > 0.05) & (r_depth[a] > 0)
        e_t = (pred - gt).norm(dim=1, keepdim=True) * px
        e_s = (stud - gt).norm(dim=1, keepdim=True) * px
        t_err.append(e_t[valid])
        t_bad.append((e_t[valid] > 1.0).double())
        s_err.append(e_s[ok_s])
        mags.append(gt.norm(dim=1, keepdim=True)[valid] * px)
        n_valid += int(valid.sum())
        both = confident & ok_s
        c_t.append(e_t[both])
        c_s.append(e_s[both])
        c_better.append((e_t[both] < e_s[both]).double())
        # what the trust gates keep of the confident pixels, judged against the geometry of this model
        grid = v2g.pixel_grid(cams.height, cams.width)
        for k in range(len(a)):
            gated, _ = trust_gates(
                (confident[k : k + 1] * conf[k : k + 1] ** config.gamma).float(),
                grid + pred[k : k + 1],
                grid + stud[k : k + 1],
                stud_ok[k : k + 1],
                frame_src=frames[a[k] : a[k] + 1],
                frame_dst=frames[b[k] : b[k] + 1],
                depth_src=r_depth[a[k] : a[k] + 1],
                depth_dst=r_depth[b[k] : b[k] + 1],
                **config.gate_kwargs(),
            )
            w = torch.where(both[k : k + 1], gated, torch.zeros_like(gated)).double()
            kept_n += int((w > 0).sum())
            kept_w += float(w.sum())
            kept_better_w += float((w * (e_t[k : k + 1] < e_s[k : k + 1])).sum())
        pairs += len(a)
    cat = lambda xs: torch.cat(xs).double()
    return {
        "teacher_epe": float(cat(t_err).mean()),
        "teacher_bad1": float(cat(t_bad).mean()),
        "student_epe": float(cat(s_err).mean()) if sum(x.numel() for x in s_err) else float("nan"),
        "gt_flow_mean": float(cat(mags).mean()),
        "pairs": pairs,
        "teacher_rule": float(teacher.describe()["rule"]) if hasattr(teacher, "describe") else float("nan"),
        "confident_fraction": sum(x.numel() for x in c_t) / max(n_valid, 1),
        "kept_fraction": kept_n / max(sum(x.numel() for x in c_t), 1),
        "kept_teacher_better": kept_better_w / kept_w if kept_w > 0 else float("nan"),
        **{
            key: float(cat(xs).mean()) if sum(x.numel() for x in xs) else float("nan")
            for key, xs in (
                ("confident_teacher_epe", c_t),
                ("confident_student_epe", c_s),
                ("confident_teacher_better", c_better),
            )
        },
    }


def scene_fingerprint(scene: SceneData) -> str:
    """A hash of what identifies a loaded scene: image names, cameras (at the loaded resolution, normalised
    frame) and SfM points. Not its path, so a cache stays valid where the data is mounted elsewhere."""
    return _hash([_hash(scene.names), _hash(scene.K), _hash(scene.w2c), _hash(scene.points)])


def run_key(
    spec: MethodSpec,
    scene: SceneData,
    train: Sequence[int],
    test: Sequence[int],
    base_config: PipelineConfig,
    seed: int,
    degrade_level: float,
    eval_every: int,
    fscore_reference: FScoreReference | None,
) -> dict[str, Any]:
    """Everything that determines one run's result (its cache key), in the JSON form it is stored in.

    The scene enters as its name (folder name) and :func:`scene_fingerprint`, with the loaded resolution.
    """
    cfg = method_config(base_config, spec, seed)
    vcfg = v2g_config(spec, seed) if spec.use_v2g else None
    config = cfg.to_dict()
    if (
        not cfg.loop.sky
    ):  # off, the sky's settings determine nothing: runs cached before they existed keep their key
        config["loop"] = {k: v for k, v in config["loop"].items() if k not in SKY_FIELDS}
    key = {
        "method": spec.name,
        "seed": seed,
        "config": config,
        "v2g": vcfg.to_dict() if vcfg else None,
        "degrade": degrade_level if spec.families else 0.0,
        "train": list(train),
        "test": list(test),
        "scene": {"name": Path(scene.root).name, "fingerprint": scene_fingerprint(scene)},
        "hw": [scene.height, scene.width],
        "eval_every": eval_every,
        "fscore": fscore_reference.key() if fscore_reference is not None else None,
    }
    if spec.use_v2g:  # V2G's flows come from the teacher: a change of its settings or rule is a different run
        key["teacher"] = flow_teacher(spec).describe()
    return json.loads(json.dumps(key))  # the form it is stored and compared in (tuples become lists)


def load_cached(
    out_dir: Path, key: dict[str, Any], *, report_only: bool = False
) -> tuple[RunResult, bool, str] | None:
    """The finished run in ``out_dir`` when its key is ``key``; with ``report_only`` also one whose key differs
    (an earlier code version) as long as it is the same method, seed, split and scene.

    Returns:
        ``(result, exact, note)`` (``exact``: the key matched; ``note``: the differing entries), or None.

    Raises:
        ConfigError: with ``report_only``, the folder holds a run of another method, seed, split or scene.
    """
    cache = Path(out_dir) / "result.pt"
    if not cache.is_file():
        return None
    saved = torch.load(cache, weights_only=False)
    if saved.get("key") == key:
        return RunResult.from_state(saved["result"]), True, ""
    if not report_only:
        return None
    old = saved.get("key", {})
    for k in ("method", "seed", "train", "test"):
        if old.get(k) != key[k]:
            raise ConfigError(f"--report-only: {cache} is a run of {k}={old.get(k)!r}, expected {key[k]!r}.")
    old_scene = old.get("scene")
    if isinstance(old_scene, dict) and old_scene.get("fingerprint") != key["scene"]["fingerprint"]:
        raise ConfigError(
            f"--report-only: {cache} is a run of another scene ({old_scene.get('name')!r}, other cameras or "
            f"points), expected {key['scene']['name']!r}."
        )
    diff = sorted(k for k in key if old.get(k) != key[k])
    return (
        RunResult.from_state(saved["result"]),
        False,
        f" (entries that differ from the current settings: {diff})",
    )


def _fingerprint(run: Any, ev: EvalScene, log: Sequence[dict[str, Any]]) -> dict[str, str]:
    cfg = run.cfg
    trajs = [run.trajectories(r) for r in range(cfg.loop.rounds)]
    poses = [t.w2c for ts in trajs for t in ts]
    steps = [r for r in log if "views" in r and "event" not in r]
    return {
        "test_views": _hash(ev.names),
        "trajectories": _hash(torch.cat(poses)) if poses else "none",
        "real_draws": _hash([r["views"][0] for r in steps]),
        "pseudo_draws": _hash([r["views"][1] for r in steps if r["views"][1] is not None])
        if cfg.loop.rounds
        else "none",
        "v2g_pairs": _hash([r["v2g"].get("pair") for r in steps if isinstance(r.get("v2g"), dict)])
        if cfg.loop.use_v2g
        else "none",
    }


def _eval_marks(total: int, every: int) -> list[int]:
    marks = list(range(every, total, every)) if every > 0 else []
    return [*marks, total]


def run_method(
    spec: MethodSpec,
    scene: SceneData,
    train: Sequence[int],
    ev: EvalScene,
    test: Sequence[int],
    base_config: PipelineConfig,
    seed: int,
    out_dir: Path,
    *,
    make_restorer: Callable[[str], Any],
    degrade_level: float,
    renderer: Any,
    device: torch.device | str = "cpu",
    eval_every: int = 0,
    progress: Progress | None = stderr_progress,
    tag: str = "",
    report_only: bool = False,
    fscore_reference: FScoreReference | None = None,
    downscale: float = 1.0,
) -> RunResult:
    """Train one method on one view setting with one seed; returns its :class:`RunResult` (cached).

    Args:
        spec: the method.
        scene: the normalised scene (normalised by ``train``'s cameras).
        train: training image indices; test: test image indices; ev: their :class:`EvalScene`.
        base_config: the shared pipeline configuration (copied; only seed / V2G / rounds change per method).
        seed: the seed.
        out_dir: the run folder.
        make_restorer: ``name -> Restorer`` (the bench resolves the scene's oracle).
        degrade_level: the level of ``spec.families``.
        renderer: a renderer.
        eval_every: evaluate the test views every this many steps for the curves (0: start and end only).
        progress: a line printer (None: silent).
        tag: a prefix for the progress lines (method and scene).
        report_only: never train: load the run's ``result.pt`` even when its key differs from the current one
            (e.g. written by an earlier code version whose configuration had other fields); the differing
            top-level entries are printed. Raises :class:`ConfigError` when the run is missing or is not this
            method, seed and split.
        fscore_reference: score the final model's F-scores against it (None: no F-scores).
        downscale: the factor the scene was read with (recorded in the run folder's ``config.json``, so that
            ``bi-flowgs render`` and ``eval`` rebuild the run from its folder like any ``train`` run).

    The run folder has the format of :mod:`..runs` (``config.json``, ``checkpoint.pt``, ``log.jsonl``,
    ``metrics.json``: this run's own test-view scores, as ``train`` writes them) plus the bench's ``result.pt``.
    """
    from ..evaluate.views import evaluate_views
    from ..loop.corefine import CoRefinement
    from .pair_figure import pair_maps

    cfg = method_config(base_config, spec, seed)
    vcfg = v2g_config(spec, seed) if spec.use_v2g else None
    key = run_key(spec, scene, train, test, base_config, seed, degrade_level, eval_every, fscore_reference)
    cache = out_dir / "result.pt"
    saved = load_cached(out_dir, key, report_only=report_only)
    if saved is not None:
        if progress:
            progress(f"{tag} cached ({out_dir})" if saved[1] else f"{tag} reused from {cache}{saved[2]}")
        return saved[0]
    if report_only:
        raise ConfigError(
            f"--report-only: no finished run at {cache}; run the bench without --report-only first."
        )
    folder = RunFolder(out_dir)
    folder.clear()  # a fresh run, never a resume of other settings
    folder.start(
        _run_config(spec, scene, train, test, cfg, vcfg, degrade_level, seed, downscale), resume=False
    )
    # 3dgs has no restoration rounds: "none", the one no-op restorer, stands in for it and is never called.
    restorer = DegradingRestorer(make_restorer(spec.restorer or "none"), spec.families, degrade_level, seed)
    restore_time = [0.0]
    teacher = flow_teacher(spec)

    def timed_restore(round_index: int, seconds: float) -> None:
        restore_time[0] += seconds

    run = CoRefinement(
        scene,
        list(train),
        cfg,
        renderer,
        restorer,
        out_dir,
        device=device,
        degrade=0.0,
        v2g_config=vcfg,
        teacher=teacher,
        progress=False,
        on_restored=timed_restore,
    )
    total = cfg.total_iterations
    curve: list[dict[str, float]] = []

    def evaluate(step: int) -> None:
        r = render_views(run.trainer, scene, test)
        from v2g.eval import psnr

        curve.append(
            {"step": step, "psnr": float(psnr(r.rgb, ev.images).mean()), "abs_rel": sparse_abs_rel(r, ev)}
        )
        if run.tb is not None:  # the curve's points are the run's test scalars too (tensorboard's test/*)
            run.tb.test(step, {"psnr": curve[-1]["psnr"], "depth_abs_rel": curve[-1]["abs_rel"]})

    evaluate(0)
    load = [_load_average()]
    train_time = 0.0
    for mark in _eval_marks(total, eval_every):
        t0 = time.perf_counter()
        run.run(stop_at=mark if mark < total else None)
        train_time += time.perf_counter() - t0
        evaluate(run.trainer.step)
        if progress:
            c = curve[-1]
            progress(
                f"{tag} step {run.trainer.step}/{total}: test PSNR {c['psnr']:.2f} dB, AbsRel "
                f"{c['abs_rel']:.4f}, {len(run.trainer.model)} Gaussians"
            )
    if run.tb is not None:
        run.tb.close()  # the last curve point came after run() closed its writer
    log = [json.loads(ln) for ln in (out_dir / "log.jsonl").read_text().splitlines() if ln.strip()]
    result = RunResult(
        method=spec.name,
        views=len(train),
        seed=seed,
        renders=render_views(run.trainer, scene, test),
        curve=curve,
        ms_per_step=1000.0 * (train_time - restore_time[0]) / max(total, 1),
        seconds=train_time,
        restore_seconds=restore_time[0],
        steps=total,
        v2g=v2g_statistics(log),
        teacher=(
            teacher_diagnostics(restorer, run.trainer, teacher=teacher, config=vcfg)
            if spec.restorer is not None
            else {}
        ),
        fingerprint=_fingerprint(run, ev, log),
        gaussians=len(run.trainer.model),
        fscore=model_fscores(run.trainer, scene, fscore_reference) if fscore_reference is not None else {},
        load=[*load, _load_average()],
        pair=pair_maps(run),
    )
    folder.write_json(
        METRICS_NAME,
        {
            **evaluate_views(run.trainer, scene, test),
            "seconds": train_time,
            "restorer": spec.restorer or "none",
            "oracle": spec.oracle,
            "v2g": spec.use_v2g,
            "method": spec.name,
            "gaussians": result.gaussians,
        },
    )
    torch.save({"key": key, "result": result.to_state()}, cache)
    return result


def _run_config(
    spec: MethodSpec,
    scene: SceneData,
    train: Sequence[int],
    test: Sequence[int],
    cfg: PipelineConfig,
    vcfg: v2g.V2GConfig | None,
    degrade_level: float,
    seed: int,
    downscale: float,
) -> dict[str, Any]:
    """The run's ``config.json`` in the format of :mod:`..runs` (what ``train`` writes, plus the method)."""
    teacher = flow_teacher(spec)
    settings = {
        "data": str(scene.root),
        "views": len(train),
        "restorer": spec.restorer or "none",
        "oracle": None,
        "degrade": degrade_level if spec.families else 0.0,
        "families": list(spec.families),
        "downscale": float(downscale),
        "dis_preset": teacher.preset,
        "dis_min_width": teacher.min_finest_width,
        "seed": int(seed),
        "no_v2g": not spec.use_v2g,
        "iterations": cfg.total_iterations,
        "method": spec.name,
        "train_names": [scene.names[i] for i in train],
        "test_names": [scene.names[i] for i in test],
    }
    return {"pipeline": cfg.to_dict(), "run": settings, "v2g": vcfg.to_dict() if vcfg is not None else None}


def _load_average() -> float:
    """The 1-minute load average (NaN where the platform has none, e.g. Windows)."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return float("nan")


def identity_checks(results: Sequence[RunResult]) -> dict[str, bool]:
    """Whether the runs of one view setting and seed used identical settings.

    Returns:
        ``{"test_views", "real_draws" (all methods), "trajectories", "pseudo_draws" (methods with
        pseudo-views), "v2g_pairs" (V2G methods with the same lambda-independent sampler)}``: True when all
        compared runs agree (vacuously True with fewer than two).
    """

    def same(key: str, runs: Sequence[RunResult]) -> bool:
        return len({r.fingerprint[key] for r in runs}) <= 1

    pseudo = [r for r in results if r.fingerprint.get("trajectories") != "none"]
    v2g_runs = [r for r in results if r.fingerprint.get("v2g_pairs") != "none"]
    return {
        "test_views": same("test_views", results),
        "real_draws": same("real_draws", results),
        "trajectories": same("trajectories", pseudo),
        "pseudo_draws": same("pseudo_draws", pseudo),
        "v2g_pairs": same("v2g_pairs", v2g_runs),
    }
