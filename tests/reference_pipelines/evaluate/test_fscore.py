"""The bench's F-scores: the default threshold rule, the reference sources, the scores of a known model and
their place in the tiny bench's table."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.evaluate.fscore import (
    FScoreReference,
    centres_fscore,
    default_tau,
    fscore_cells,
    fscore_reference,
    model_fscores,
    reference_summary,
)
from v2g.reference_pipelines.gs.gaussians import GaussianModel

import v2g.eval as ve
from v2g.errors import ConfigError, MissingDependencyError, ShapeError


def _one_camera_scene() -> SimpleNamespace:
    K = torch.tensor([[[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]], dtype=torch.float64)
    return SimpleNamespace(
        K=K,
        w2c=torch.eye(4, dtype=torch.float64)[None],
        height=48,
        width=64,
        normalization=None,
        depth_gt=None,
        root=Path("nowhere"),
    )


def test_default_tau_is_two_pixels_at_the_median_seen_depth() -> None:
    pts = torch.tensor(
        [
            [0.0, 0.0, 2.0],  # seen, z = 2
            [0.1, 0.0, 4.0],  # seen, z = 4
            [0.0, 0.0, -3.0],  # behind the camera: not counted
            [50.0, 0.0, 1.0],  # outside the image: not counted
        ],
        dtype=torch.float64,
    )
    tau, rule = default_tau(_one_camera_scene(), pts)  # type: ignore[arg-type]
    assert tau == pytest.approx(2.0 * 3.0 / 100.0)
    assert "median depth 3" in rule and "fx 100" in rule


def test_default_tau_refuses_points_no_camera_sees() -> None:
    with pytest.raises(ConfigError, match="no reference point projects"):
        default_tau(_one_camera_scene(), torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64))  # type: ignore[arg-type]


def test_reference_sources_and_errors(tmp_path: Path) -> None:
    scene = _one_camera_scene()
    reason = fscore_reference(scene)  # type: ignore[arg-type]
    assert isinstance(reason, str) and "no depth_gt" in reason and "--gt-points" in reason
    assert reference_summary(reason).startswith("F-scores n/a:")
    with pytest.raises(ConfigError, match="--tau"):
        fscore_reference(scene, tau=0.0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="--gt-points"):
        fscore_reference(scene, gt_points=tmp_path / "missing.npy")  # type: ignore[arg-type]
    path = tmp_path / "pts.npy"
    np.save(path, np.array([[0.0, 0.0, 2.0], [0.0, 0.1, 2.0]]))
    ref = fscore_reference(scene, gt_points=path, tau=0.05)  # type: ignore[arg-type]
    assert not isinstance(ref, str)
    assert (
        ref.tau == 0.05 and ref.tau_rule == "given" and ref.source == str(path) and ref.points.shape == (2, 3)
    )
    assert "tau = 0.05" in reference_summary(ref)


def _model_at(points: torch.Tensor) -> GaussianModel:
    n = points.shape[0]
    params = {
        "means": points.float(),
        "scales": torch.full((n, 3), -3.0),
        "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        "opacities": torch.zeros(n),
        "sh0": torch.zeros(n, 1, 3),
        "shN": torch.zeros(n, 0, 3),
    }
    return GaussianModel(params, sh_degree=0)


def test_centres_on_the_reference_score_one_and_far_centres_zero(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_open3d() -> None:
        raise MissingDependencyError("open3d is not installed (test)")

    monkeypatch.setattr(ve, "import_open3d", no_open3d)
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(400, 3, generator=g, dtype=torch.float64) * 2 + torch.tensor(
        [-1.0, -1.0, 2.0], dtype=torch.float64
    )
    ref = FScoreReference(pts, 0.05, "test", "given", icp="rigid")
    scene = _one_camera_scene()
    on = model_fscores(SimpleNamespace(model=_model_at(pts)), scene, ref)  # type: ignore[arg-type]
    assert on["gaussians"]["fscore"] == pytest.approx(1.0) and on["gaussians"]["icp"] == "none"
    assert "open3d" in on["gaussians"]["icp_unavailable"] and "open3d" in on["surface"]["unavailable"]
    far = model_fscores(SimpleNamespace(model=_model_at(pts + 10.0)), scene, ref)  # type: ignore[arg-type]
    assert far["gaussians"]["fscore"] == 0.0
    assert fscore_cells(on) == {"fscore_gaussians": pytest.approx(1.0), "fscore_surface": None}
    assert centres_fscore(_model_at(pts), scene, ref) == on["gaussians"]  # type: ignore[arg-type]
    with_nan = pts.clone()
    with_nan[0, 1] = float("nan")  # a diverged Gaussian: scored without it, and counted
    res = model_fscores(SimpleNamespace(model=_model_at(with_nan)), scene, ref)  # type: ignore[arg-type]
    assert res["gaussians"]["nonfinite_centres"] == 1 and res["gaussians"]["fscore"] > 0.99
    with pytest.raises(ShapeError, match="non-finite"):
        ve.tnt_fscore(with_nan, pts, 0.05, icp=False)
    same_frame = FScoreReference(
        pts, 0.05, "depth_gt", "given"
    )  # icp "none": no open3d needed, none asked for
    res = model_fscores(SimpleNamespace(model=_model_at(pts)), scene, same_frame)  # type: ignore[arg-type]
    assert res["gaussians"]["icp"].startswith("none") and "icp_unavailable" not in res["gaussians"]


def test_icp_modes(tmp_path: Path) -> None:
    path = tmp_path / "pts.npy"
    np.save(path, np.array([[0.0, 0.0, 2.0]]))
    scene = _one_camera_scene()
    assert fscore_reference(scene, gt_points=path, tau=0.1).icp == "similarity"  # type: ignore[union-attr, arg-type]
    assert fscore_reference(scene, gt_points=path, tau=0.1, icp="rigid").icp == "rigid"  # type: ignore[union-attr, arg-type]
    with pytest.raises(ConfigError, match="--fscore-icp"):
        fscore_reference(scene, gt_points=path, tau=0.1, icp="affine")  # type: ignore[arg-type]


def test_the_tiny_bench_reports_fscores(tiny_bench: dict[str, Any]) -> None:
    result = tiny_bench["result"]
    for r in result["_runs"].values():
        f = r.fscore["gaussians"]
        assert 0.0 <= f["precision"] <= 1.0 and 0.0 <= f["recall"] <= 1.0 and 0.0 <= f["fscore"] <= 1.0
        assert f["tau"] > 0 and f["num_gt"] > 0
        assert f["icp"].startswith("none")  # depth_gt is in the model's frame: nothing to register
        try:
            ve.import_open3d()
            fused = True
        except MissingDependencyError:
            fused = False
        assert ("fscore" in r.fscore["surface"]) == fused  # the fusion needs open3d
    row = result["table"][3]["v2g:classical"]
    assert row["fscore_gaussians"] is not None
    text = (tiny_bench["out"] / "report.md").read_text()
    assert "F centres" in text and "F-scores (T&T, appendix D) at tau" in text and "from depth_gt" in text
