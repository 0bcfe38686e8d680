"""Evaluate trained Gaussians on a dataset's test views (``bi-flowgs eval``; paper section 4, appendix C, D).

Everything is measured in the **dataset's own frame** (the frame of its ``sparse/0``): the pipeline trains on
a normalised copy of the scene, so rendered depths are mapped back with the run's :class:`SceneNormalization`
(RMSE and SqRel are then in dataset units; ratio metrics do not depend on it). Per method and test split:

- rendering: PSNR, SSIM and LPIPS from :mod:`v2g.eval` (LPIPS only from local weight files, else ``None``
  with the reason in ``lpips_unavailable``);
- sparse depth (appendix C): the SfM points projected into every test view, restricted to the points each view
  observes (its SfM tracks; stated in the output as ``"visibility": "tracks"``), intersection of the valid
  points across the compared methods, the nearest 85 % per view, pooled; the eight metrics flat in the result
  (``abs_rel`` ... ``delta3``, ``num_points``) and Geo. Avg against a named baseline when one is given;
- dense depth against ``depth_gt`` where the scene has it (``"dense"``, every valid pixel,
  ``keep_fraction=1``);
- SfM-track reprojection error: each test view is the source, its target the other test view sharing the most
  tracks (the same pairs for every method); per pair and pooled summaries, heat maps with one shared colour
  scale;
- optionally the T&T F-score of the Gaussian centres (``--tau``), against ``--gt-points`` or, on scenes with
  ``depth_gt``, the ground-truth depth of every view back-projected; ICP refinement when open3d is installed
  (else evaluated as aligned and labelled ``"icp": false``).

A single run's evaluation intersects nothing (one method); :mod:`.bench` evaluates several methods together
through :func:`evaluate_methods`, which applies the intersection.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

import v2g.eval as ve
from v2g.errors import ConfigError, MissingDependencyError, MissingWeightsError
from v2g.eval.table import DEFAULT_COLUMNS

from .data.scene import SceneData

__all__ = [
    "EvalScene",
    "ViewRenders",
    "add_eval_parser",
    "add_lpips_options",
    "evaluate_methods",
    "evaluate_run",
    "load_lpips_or_reason",
    "load_run",
    "render_views",
    "reprojection_errors",
    "sparse_abs_rel",
    "write_reprojection_maps",
]

REPROJ_KEYS = ("mean", "median", "p90", "rmse")
#: Columns of ``metrics.md`` (the paper's, without ms/step, plus the mean track reprojection error).
EVAL_COLUMNS = (*[c for c in DEFAULT_COLUMNS if c != "ms_per_step"], "reproj_mean", "num_points")


@dataclass
class ViewRenders:
    """Renders of the evaluated views, in the dataset's frame.

    Attributes:
        rgb: (V, 3, H, W) in [0, 1] (clamped).
        depth: (V, 1, H, W) camera z in dataset units.
        alpha: (V, 1, H, W) rendered opacity.
    """

    rgb: Tensor
    depth: Tensor
    alpha: Tensor


@dataclass
class EvalScene:
    """The test views of a scene and its SfM tracks, in the dataset's own frame.

    Attributes:
        names: V image names of the evaluated views.
        indices: V image indices into the scene.
        images: (V, 3, H, W) ground-truth images in [0, 1].
        K: (V, 3, 3) intrinsics in pixels at H x W.
        w2c: (V, 4, 4) world-to-camera (dataset frame, OpenCV).
        points: (P, 3) SfM points (dataset frame).
        visible: (V, P) bool, point observed in the view (SfM tracks).
        depth_gt: (V, 1, H, W) ground-truth z in dataset units (0 = none), or None.
        track_point, track_image, track_xy: the scene's flat track table (image indices of the whole scene).
        pairs: reprojection pairs (source, target) as positions into the V views.
    """

    names: list[str]
    indices: list[int]
    images: Tensor
    K: Tensor
    w2c: Tensor
    points: Tensor
    visible: Tensor
    depth_gt: Tensor | None
    track_point: Tensor
    track_image: Tensor
    track_xy: Tensor
    pairs: list[tuple[int, int]]

    @property
    def height(self) -> int:
        return int(self.images.shape[-2])

    @property
    def width(self) -> int:
        return int(self.images.shape[-1])

    @classmethod
    def from_scene(cls, scene: SceneData, indices: Sequence[int]) -> EvalScene:
        """Collect the views ``indices`` of ``scene`` (normalised or not) in the dataset's frame.

        Raises:
            ConfigError: no views given.
        """
        idx = [int(i) for i in indices]
        if not idx:
            raise ConfigError("EvalScene.from_scene: expected at least one view index, got none.", actual=idx)
        norm = scene.normalization
        w2c = scene.w2c[idx].double()
        points = scene.points.double()
        depth_gt = None if scene.depth_gt is None else scene.depth_gt[idx].double()[:, None]
        if norm is not None:
            w2c, points = norm.w2c_to_dataset(w2c), norm.points_to_dataset(points)
            depth_gt = None if depth_gt is None else norm.depth_to_dataset(depth_gt)
        visible = ve.track_visibility(scene.track_point, scene.track_image, points.shape[0], idx)
        pairs = _pairs_by_shared_tracks(visible)
        return cls(
            names=[scene.names[i] for i in idx],
            indices=idx,
            images=torch.stack([scene.image(i) for i in idx]),
            K=scene.K[idx].double(),
            w2c=w2c,
            points=points,
            visible=visible,
            depth_gt=depth_gt,
            track_point=scene.track_point,
            track_image=scene.track_image,
            track_xy=scene.track_xy,
            pairs=pairs,
        )


def _pairs_by_shared_tracks(visible: Tensor) -> list[tuple[int, int]]:
    """Each view paired with the other view sharing the most tracks (lowest index on ties); none for V = 1."""
    v = visible.shape[0]
    if v < 2:
        return []
    shared = visible.double() @ visible.double().T
    shared.fill_diagonal_(-1.0)
    return [(a, int(torch.argmax(shared[a]))) for a in range(v)]


@torch.no_grad()
def render_views(trainer: Any, scene: SceneData, indices: Sequence[int]) -> ViewRenders:
    """Render the views ``indices`` of ``scene`` (the run's normalised scene) with a trainer's Gaussians.

    Args:
        trainer: a :class:`~.trainer.SceneTrainer` (or anything with its ``render_chunked``).
        scene: the scene in the frame the Gaussians live in.
        indices: image indices.

    Returns:
        :class:`ViewRenders` on the CPU with depth in dataset units.
    """
    idx = [int(i) for i in indices]
    out = trainer.render_chunked(scene.K[idx].float(), scene.w2c[idx].float(), scene.width, scene.height)
    depth = out.depth.double().cpu()
    if scene.normalization is not None:
        depth = scene.normalization.depth_to_dataset(depth)
    return ViewRenders(out.rgb.clamp(0, 1).float().cpu(), depth, out.alpha.double().cpu())


def load_lpips_or_reason(
    backbone: str | None, linear: str | None, net: str = "alex"
) -> tuple[Any, str | None]:
    """An LPIPS model from two local files, or ``(None, reason)`` when they are not given or cannot be loaded.

    Weights are never downloaded: without both paths LPIPS is reported unavailable, never estimated.
    """
    if backbone is None or linear is None:
        return None, (
            "no LPIPS weights given (--lpips-backbone and --lpips-linear, local files; v2g never "
            "downloads weights)"
        )
    try:
        return ve.load_lpips(backbone, linear, net=net), None
    except (MissingWeightsError, ConfigError) as e:
        return None, str(e)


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
            p = out_dir / f"reproj_{_slug(n)}_{Path(ev.names[a]).stem}_to_{Path(ev.names[b]).stem}.png"
            ve.save_png(p, img)
            paths[n].append(p)
    return float(vmax), paths


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


# -- one run folder ------------------------------------------------------------------------------------------
def load_run(run_dir: Path, data: Path, device: str = "cpu") -> tuple[Any, SceneData, Any, dict[str, Any]]:
    """Rebuild a finished run's trainer (last checkpoint) and its scene and split.

    Returns:
        ``(trainer, scene, split, config)``: the scene normalised as in training.

    Raises:
        ConfigError: ``run_dir`` is not a run folder, or ``data`` lacks the run's training views.
    """
    from .checkpoint import CHECKPOINT_NAME, load_checkpoint
    from .cli import _device, _load_scene, _renderer
    from .config import PipelineConfig
    from .gaussians import GaussianModel
    from .trainer import SceneTrainer

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").is_file() or not (run_dir / CHECKPOINT_NAME).is_file():
        raise ConfigError(
            f"--run: {run_dir} is not a finished run folder (needs config.json and {CHECKPOINT_NAME}).",
            actual=str(run_dir),
        )
    config = json.loads((run_dir / "config.json").read_text())
    settings = config["run"]
    scene, split = _load_scene(Path(data), int(settings["views"]), float(settings["downscale"]))
    train_names = [scene.names[i] for i in split.train]
    if train_names != settings["train_names"]:
        raise ConfigError(
            f"--data: {data} does not have the training views the run was trained on "
            f"({settings['train_names']}).",
            expected=settings["train_names"],
            actual=train_names,
        )
    dev = _device(device)
    cfg = PipelineConfig.from_dict(config["pipeline"])
    ck = load_checkpoint(run_dir / CHECKPOINT_NAME)["trainer"]
    model = GaussianModel(ck["params"], sh_degree=ck["sh_degree"])
    trainer = SceneTrainer(model, cfg, _renderer(dev), ck["scene_extent"], dev)
    trainer.step = int(ck["step"])  # the SH degree in use at the end of training
    return trainer, scene, split, config


def gt_points_from_depth(scene: SceneData, stride: int = 2) -> Tensor:
    """(M, 3) dataset-frame points from every view's ``depth_gt`` (every ``stride``-th pixel), for F-scores.

    Raises:
        ConfigError: the scene has no ``depth_gt``.
    """
    if scene.depth_gt is None:
        raise ConfigError(
            f"the scene {scene.root} has no depth_gt/ to build reference points from; pass "
            "--gt-points FILE (.npy (M, 3) or .ply)."
        )
    h, w = scene.height, scene.width
    ys, xs = torch.meshgrid(torch.arange(0, h, stride), torch.arange(0, w, stride), indexing="ij")
    uv = torch.stack([xs.flatten() + 0.5, ys.flatten() + 0.5], -1).double()
    ev = EvalScene.from_scene(scene, list(range(len(scene))))
    d = ev.depth_gt[:, 0, ys.flatten(), xs.flatten()]  # type: ignore[index]
    pts = ve.backproject_points(uv.expand(len(scene), -1, -1), d, ev.K, ev.w2c)
    return pts[d > 0]


def _read_points(path: Path) -> Tensor:
    if path.suffix == ".npy":
        return torch.from_numpy(np.load(path)).double().reshape(-1, 3)
    from .ply import read_ply

    return read_ply(path).means.detach().double()


def fscore_of_model(model: Any, scene: SceneData, gt: Tensor, tau: float) -> dict[str, Any]:
    """T&T F-score of the Gaussian centres (dataset frame) against ``gt``; ICP only with open3d installed."""
    from .corefine import dataset_frame_model

    means = dataset_frame_model(model, scene).means.detach().double()
    try:
        ve.import_open3d()
        icp, why = True, None
    except MissingDependencyError as e:
        icp, why = False, str(e)
    res = ve.tnt_fscore(means, gt, tau, icp=icp).as_dict()
    return {**res, "icp": icp, **({"icp_unavailable": why} if why else {})}


def evaluate_run(
    run_dir: str | Path,
    data: str | Path,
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
        run_dir: a folder written by ``bi-flowgs train``.
        data: the scene folder it was trained on.
        out: output folder (default ``run_dir / "eval"``).
        device: ``cpu`` or ``cuda``.
        lpips_backbone, lpips_linear, lpips_net: local LPIPS weights (see :func:`v2g.eval.load_lpips`).
        tau: F-score threshold in dataset units (None: no F-score).
        gt_points: reference points for the F-score (default: from ``depth_gt``).

    Returns:
        The metrics dict written to ``metrics.json``.
    """
    import cv2

    trainer, scene, split, config = load_run(Path(run_dir), Path(data), device)
    out_dir = Path(out) if out is not None else Path(run_dir) / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    ev = EvalScene.from_scene(scene, split.test)
    r = render_views(trainer, scene, split.test)
    lp, reason = load_lpips_or_reason(lpips_backbone, lpips_linear, lpips_net)
    name = Path(run_dir).name or "run"
    metrics = evaluate_methods({name: r}, ev, lpips_model=lp, lpips_reason=reason)[name]
    metrics.update(
        {
            "run": str(run_dir),
            "data": str(data),
            "test_views": ev.names,
            "train_views": config["run"]["train_names"],
            "restorer": config["run"].get("restorer"),
            "oracle": config["run"].get("restorer") == "oracle",
            "v2g": not config["run"].get("no_v2g"),
            "depth_units": "dataset",
            "intersection": "single method (no intersection)",
        }
    )
    if tau is not None:
        gt = _read_points(Path(gt_points)) if gt_points is not None else gt_points_from_depth(scene)
        metrics["fscore_gaussians"] = fscore_of_model(trainer.model, scene, gt, float(tau))
    vmax, _ = write_reprojection_maps({name: r}, ev, out_dir / "reprojection")
    metrics["reproj_vmax"] = vmax
    (out_dir / "renders").mkdir(exist_ok=True)
    for k, n in enumerate(ev.names):
        img = (r.rgb[k].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
        cv2.imwrite(str(out_dir / "renders" / f"{Path(n).stem}.png"), img[..., ::-1])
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
        extra.append(
            f"\nF-score of the Gaussian centres at tau {f['tau']:g}: P {f['precision']:.4f}, R "
            f"{f['recall']:.4f}, F {f['fscore']:.4f} (ICP: {'yes' if f['icp'] else 'no, open3d missing'})."
        )
    (out_dir / "metrics.md").write_text(f"# Evaluation of {run_dir}\n\n" + table + "\n".join(extra) + "\n")
    return metrics


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Tensor):
        return x.tolist()
    return str(x)


def add_lpips_options(p: argparse.ArgumentParser) -> None:
    """``--lpips-backbone``, ``--lpips-linear``, ``--lpips-net`` (local weight files; never downloaded)."""
    p.add_argument("--lpips-backbone", default=None, metavar="PATH", help="local AlexNet/VGG16 state dict")
    p.add_argument("--lpips-linear", default=None, metavar="PATH", help="local LPIPS linear heads (alex.pth)")
    p.add_argument("--lpips-net", choices=("alex", "vgg"), default="alex")


def add_eval_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``bi-flowgs eval --run RUN --data DIR`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "eval", help="evaluate a run on its test views: metrics.json, a Markdown table, maps"
    )
    p.add_argument("--run", required=True, help="a run folder written by `bi-flowgs train`")
    p.add_argument("--data", required=True, help="the run's scene folder")
    p.add_argument("--out", default=None, help="output folder (default: RUN/eval)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    add_lpips_options(p)
    p.add_argument(
        "--tau", type=float, default=None, help="F-score threshold in dataset units (default: none)"
    )
    p.add_argument(
        "--gt-points", default=None, metavar="FILE", help="F-score reference points (.npy or .ply)"
    )
    p.set_defaults(func=_cmd_eval)
    return p


def _cmd_eval(args: argparse.Namespace) -> int:
    m = evaluate_run(
        args.run,
        args.data,
        out=args.out,
        device=args.device,
        lpips_backbone=args.lpips_backbone,
        lpips_linear=args.lpips_linear,
        lpips_net=args.lpips_net,
        tau=args.tau,
        gt_points=args.gt_points,
    )
    keys = ("psnr", "ssim", "lpips", "abs_rel", "delta1", "reproj_mean", "num_points")
    print(json.dumps({k: m.get(k) for k in keys}, indent=1))
    print(f"wrote {Path(args.out) if args.out else Path(args.run) / 'eval'}/metrics.json and metrics.md")
    return 0
