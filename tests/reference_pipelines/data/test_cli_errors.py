"""Hostile scene folders through ``bi-flowgs train``: one line on stderr naming the file, exit status 2, no run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from v2g.reference_pipelines.cli import main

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
    argv = ["train", "--data", str(root), "--views", "3", "--out", str(out), "--iterations", "2"]
    assert main([*argv, "--downscale", "1", "--restorer", "none", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bi-flowgs train: error: ") and "\n" not in err and match in err, err
    assert not (out / "checkpoint.pt").exists()
