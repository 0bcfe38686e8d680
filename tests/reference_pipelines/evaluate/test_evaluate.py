"""``bi-flowgs eval``: the run-folder evaluation and the multi-method evaluation on known answers."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest
import torch
from v2g.reference_pipelines.cli.eval import add_eval_parser
from v2g.reference_pipelines.evaluate import (
    EvalScene,
    FScoreReference,
    ViewRenders,
    centres_fscore,
    evaluate_methods,
    evaluate_run,
    gt_points_from_depth,
    reprojection_errors,
)
from v2g.reference_pipelines.evaluate.views import _pairs_by_shared_tracks
from v2g.reference_pipelines.runs import RunFolder

from v2g.errors import ConfigError
from v2g.eval import DEPTH_METRICS

EXPECTED_KEYS = {"psnr", "ssim", "lpips", "lpips_unavailable", *DEPTH_METRICS, "num_points", "reproj_mean",
                 "reproj_median", "reproj_pairs", "dense", "test_views", "train_views", "oracle",
                 "v2g"}  # fmt: skip


def test_eval_run_writes_metrics_json_and_table(tiny_run: Path, bench_scene: Path, tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_eval_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["eval", "--run", str(tiny_run), "--data", str(bench_scene), "--out", str(tmp_path)]
    )
    assert args.func(args) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert EXPECTED_KEYS <= set(m)
    assert m["test_views"] == ["v00.png", "v04.png", "v07.png"] and m["num_points"] > 0
    assert m["lpips"] is None and "needs local weight files" in m["lpips_unavailable"]
    assert len(m["reproj_pairs"]) == 3 and math.isfinite(m["reproj_mean"])
    table = (tmp_path / "metrics.md").read_text()
    assert "| Method | PSNR↑ | SSIM↑ | LPIPS↓ | AbsRel↓" in table and "| n/a |" in table
    stems = ["v00.png", "v04.png", "v07.png"]
    for sub in ("rgb", "depth", "depth_error", "gt/rgb", "gt/depth"):  # the tiny scene has depth_gt
        assert sorted(p.name for p in (tmp_path / "renders" / sub).iterdir()) == stems, sub
    assert len(list((tmp_path / "reprojection").iterdir())) == 3
    # one SSIM, one PSNR, one dense AbsRel: train's metrics.json and eval report the same numbers for one model
    from v2g.reference_pipelines.evaluate.views import evaluate_views

    run = RunFolder(tiny_run).load(bench_scene)
    ref = evaluate_views(run.trainer, run.scene, run.split.test)
    assert m["dense"]["abs_rel"] == pytest.approx(ref["depth_abs_rel"], rel=1e-5)
    assert m["ssim"] == pytest.approx(ref["ssim"], rel=1e-6) and m["psnr"] == pytest.approx(
        ref["psnr"], rel=1e-6
    )
    trained = json.loads((tiny_run / "metrics.json").read_text())
    assert trained["ssim"] == pytest.approx(m["ssim"], rel=1e-6)


def test_eval_fscore_is_the_bench_centres_fscore(tiny_run: Path, bench_scene: Path, tmp_path: Path) -> None:
    """``eval --tau`` scores the centres with the bench's function: similarity ICP (with open3d), depth_gt points."""
    m = evaluate_run(tiny_run, bench_scene, out=tmp_path, tau=0.1)
    run = RunFolder(tiny_run).load(bench_scene)
    reference = FScoreReference(gt_points_from_depth(run.scene), 0.1, "depth_gt", "given", icp="similarity")
    f = m["fscore_gaussians"]
    assert f == centres_fscore(run.trainer.model, run.scene, reference)
    assert f["tau"] == 0.1 and f["num_gt"] > 0 and 0.0 <= f["fscore"] <= 1.0 and f["nonfinite_centres"] == 0
    assert json.loads((tmp_path / "metrics.json").read_text())["fscore_gaussians"] == f
    icp = "no, open3d missing" if "icp_unavailable" in f else "yes"
    assert (
        f"F-score of the Gaussian centres at tau 0.1: P {f['precision']:.4f}, R {f['recall']:.4f}, "
        f"F {f['fscore']:.4f} (ICP: {icp})." in (tmp_path / "metrics.md").read_text()
    )


def test_eval_run_bad_folder(tmp_path: Path, bench_scene: Path) -> None:
    with pytest.raises(ConfigError, match="is not a run folder"):
        evaluate_run(tmp_path, bench_scene)


def _plane_scene() -> tuple[EvalScene, torch.Tensor]:
    """Three cameras looking down +z at the plane z = 5 (identity rotations, shifted in x): depth 5."""
    h, w = 24, 32
    K = torch.tensor([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]], dtype=torch.float64).expand(3, 3, 3).clone()
    w2c = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    w2c[:, 0, 3] = torch.tensor([0.0, -0.3, 0.4])
    g = torch.Generator().manual_seed(0)
    pts = torch.cat(
        [
            torch.rand(40, 2, generator=g, dtype=torch.float64) * 2 - 1,
            torch.full((40, 1), 5.0, dtype=torch.float64),
        ],
        1,
    )
    tp, ti, txy = [], [], []
    for v in range(3):
        x = pts + w2c[v, :3, 3]
        uv = (K[v] @ x.T).T
        uv = uv[:, :2] / uv[:, 2:]
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        for p in torch.nonzero(ok).flatten().tolist():
            tp.append(p)
            ti.append(v)
            txy.append(uv[p])
    track_point, track_image = torch.tensor(tp), torch.tensor(ti)
    from v2g.eval import track_visibility

    visible = track_visibility(track_point, track_image, len(pts), [0, 1, 2])
    ev = EvalScene(
        names=["a.png", "b.png", "c.png"],
        indices=[0, 1, 2],
        images=torch.full((3, 3, h, w), 0.5),
        K=K,
        w2c=w2c,
        points=pts,
        visible=visible,
        depth_gt=torch.full((3, 1, h, w), 5.0, dtype=torch.float64),
        track_point=track_point,
        track_image=track_image,
        track_xy=torch.stack(txy).float(),
        pairs=_pairs_by_shared_tracks(visible),
    )
    return ev, torch.full((3, 1, h, w), 5.0, dtype=torch.float64)


def test_perfect_depth_gives_zero_error_and_known_geo_avg() -> None:
    ev, depth = _plane_scene()
    alpha = torch.ones_like(depth)
    perfect = ViewRenders(ev.images.clone(), depth, alpha)
    wrong = ViewRenders(ev.images.clone(), depth * 1.1, alpha)
    errs = reprojection_errors(perfect, ev)
    assert len(errs) == 3 and all(bool(e.valid.any()) for _, e in errs)
    assert max(float(e.error[e.valid].abs().max()) for _, e in errs) < 1e-3  # float32 keypoints
    assert min(float(e.error[e.valid].max()) for _, e in reprojection_errors(wrong, ev)) > 0.1
    m = evaluate_methods({"perfect": perfect, "wrong": wrong}, ev, baseline="wrong")
    assert m["perfect"]["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert m["wrong"]["abs_rel"] == pytest.approx(0.1, rel=1e-9)
    assert m["perfect"]["num_points"] == m["wrong"]["num_points"] > 0
    # five lower-is-better metrics improve by 100 %, the three deltas are 1 for both (ratio 1.1 < 1.25)
    assert m["perfect"]["geo_avg"] == pytest.approx(5 / 8, rel=1e-9)
    assert m["wrong"]["geo_avg"] == 0.0
    assert m["perfect"]["dense"]["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert m["perfect"]["psnr"] == math.inf and m["perfect"]["lpips"] is None


def test_opacity_rule_and_intersection_across_methods() -> None:
    ev, depth = _plane_scene()
    alpha = torch.ones_like(depth)
    holes = alpha.clone()
    holes[:, :, :, :16] = 0.05  # not > 0.05: the left half is invalid for this method
    a = evaluate_methods({"a": ViewRenders(ev.images, depth, alpha)}, ev)
    both = evaluate_methods(
        {"a": ViewRenders(ev.images, depth, alpha), "b": ViewRenders(ev.images, depth, holes)}, ev
    )
    assert both["a"]["num_points"] == both["b"]["num_points"] < a["a"]["num_points"]


def test_pairs_by_shared_tracks_known_answer() -> None:
    vis = torch.tensor([[1, 1, 1, 0], [1, 1, 0, 0], [0, 1, 1, 1]], dtype=torch.bool)
    # shared: (0,1)=2, (0,2)=2, (1,2)=1 -> 0 pairs with 1 (lowest index on ties), 1 with 0, 2 with 0
    assert _pairs_by_shared_tracks(vis) == [(0, 1), (1, 0), (2, 0)]
    assert _pairs_by_shared_tracks(vis[:1]) == []


def test_evaluate_methods_errors() -> None:
    ev, depth = _plane_scene()
    r = ViewRenders(ev.images, depth, torch.ones_like(depth))
    with pytest.raises(ConfigError, match="baseline 'x' is not one of the methods"):
        evaluate_methods({"a": r}, ev, baseline="x")
    with pytest.raises(ConfigError, match="at least one method"):
        evaluate_methods({}, ev)


def test_a_run_with_the_sky_is_evaluated_with_its_sky(bench_scene: Path, tmp_path: Path) -> None:
    from v2g.reference_pipelines.cli import main
    from v2g.reference_pipelines.evaluate.views import evaluate_views

    from ..helpers import train_argv

    out = tmp_path / "run"
    assert main(train_argv(bench_scene, out, "--loop.sky", "true", "--loop.sky-size", "4", "8")) == 0
    run = RunFolder(out).load(bench_scene)
    assert run.trainer.sky is not None and not bool((run.trainer.sky.texture == 0.5).all())
    trained = json.loads((out / "metrics.json").read_text())
    assert evaluate_views(run.trainer, run.scene, run.split.test)["psnr"] == pytest.approx(
        trained["psnr"], rel=1e-6
    )
    run.trainer.sky = None  # the same Gaussians over the black background score differently: the sky was used
    assert evaluate_views(run.trainer, run.scene, run.split.test)["psnr"] != pytest.approx(
        trained["psnr"], rel=1e-6
    )
