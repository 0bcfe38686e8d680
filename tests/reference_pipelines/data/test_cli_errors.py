"""Hostile scene folders through ``bi-flowgs train``: one line on stderr naming the file, exit status 2, no run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from v2g.reference_pipelines.cli import main

from v2g.errors import ConfigError

from ..helpers import build_tiny_scene
from .scenes import make_tiny_scene


def _truncate(root, name):
    p = root / "sparse" / "0" / name
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])


def _split_dup(root):
    (root / "split.json").write_text(
        json.dumps({"train_3": ["img_001.png", "img_001.png", "img_005.png"], "test": ["img_000.png"]})
    )


def _uint16_depth(root):
    np.save(root / "depth_gt" / "img_000.npy", np.full((30, 40), 1500, np.uint16))


def _nan_depth(root):
    np.save(root / "depth_gt" / "img_000.npy", np.full((30, 40), np.nan, np.float32))


def _png_depth(root):
    (root / "depth_gt" / "img_000.npy").unlink()
    (root / "depth_gt" / "img_000.png").write_bytes(b"\x89PNG\r\n\x1a\n")


CASES = {
    "truncated images.bin": (lambda r: _truncate(r, "images.bin"), "images.bin is damaged"),
    "truncated points3D.bin": (lambda r: _truncate(r, "points3D.bin"), "points3D.bin is damaged"),
    "missing points3D.bin": (lambda r: (r / "sparse" / "0" / "points3D.bin").unlink(), "lacks points3D.bin"),
    "duplicated split name": (_split_dup, "more than once"),
    "uint16 depth_gt": (_uint16_depth, "--depth-scale"),
    "all-NaN depth_gt": (_nan_depth, "has no valid depth"),
    "depth_gt not .npy": (_png_depth, "img_000.png is not a .npy file"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_train_refuses_hostile_scenes_in_one_line(tmp_path, capsys, case):
    damage, match = CASES[case]
    root = tmp_path / "scene"
    make_tiny_scene(root, depth=True)
    damage(root)
    out = tmp_path / "run"
    argv = ["train", "--data", str(root), "--views", "3", "--out", str(out), "--iterations", "3"]
    assert main([*argv, "--downscale", "1", "--restorer", "none", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bi-flowgs train: error: ") and "\n" not in err and match in err, err
    assert not (out / "checkpoint.pt").exists()


@pytest.mark.parametrize("factor", ["1000", "inf", "nan", "0.5"])
def test_train_refuses_a_downscale_out_of_range(tmp_path, capsys, factor):
    root = tmp_path / "scene"
    make_tiny_scene(root)
    argv = ["train", "--data", str(root), "--out", str(tmp_path / "run"), "--downscale", factor]
    assert main([*argv, "--views", "3", "--iterations", "3", "--restorer", "none", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "downscale" in err, err


def _millimetres(root):
    for f in (root / "depth_gt").iterdir():
        if f.suffix == ".npy":
            np.save(f, np.round(np.load(f) * 1000).astype(np.uint16))


def test_depth_scale_flag_reaches_the_reader(tmp_path):
    from v2g.reference_pipelines.cli.train import parse_train_argv
    from v2g.reference_pipelines.data.arguments import read_options
    from v2g.reference_pipelines.session import load_scene

    root = tmp_path / "scene"
    make_tiny_scene(root, depth=True)
    _millimetres(root)
    args = parse_train_argv(["train", "--data", str(root), "--out", "x", "--depth-scale", "0.001"])
    scene, _ = load_scene(root, 3, 1.0, **read_options(args))
    raw = np.load(root / "depth_gt" / "img_000.npy")
    ratio = scene.depth_gt[0].numpy() / (raw * 0.001)  # the normalisation scales depth by one factor
    assert np.allclose(ratio, scene.normalization.scale, rtol=1e-5)
    with pytest.raises(ConfigError, match="--depth-scale"):
        load_scene(
            root, 3, 1.0, **read_options(parse_train_argv(["train", "--data", str(root), "--out", "x"]))
        )


@pytest.mark.slow
def test_depth_scale_flag_reads_integer_depth(tmp_path):
    """uint16 millimetres with --depth-scale 0.001: trained, scored against depth_gt, recorded for reloading."""
    from v2g.reference_pipelines.runs import RunFolder

    root = build_tiny_scene(tmp_path / "scene")  # 120 SfM points: no random init
    _millimetres(root)
    out = tmp_path / "run"
    argv = ["train", "--data", str(root), "--views", "3", "--out", str(out), "--iterations", "3", "--quiet"]
    assert main([*argv, "--downscale", "1", "--restorer", "none", "--depth-scale", "0.001"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    config = json.loads((out / "config.json").read_text())
    assert "depth_abs_rel" in metrics and config["run"]["depth_scale"] == 0.001
    trained = RunFolder(out).load(root)
    assert trained.scene.depth_gt is not None and float(trained.scene.depth_gt.max()) > 0
