"""Markdown result tables, SfM track tables, and import hygiene of v2g.eval."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from v2g.errors import ConfigError, ShapeError
from v2g.eval import format_cell, metrics_table, shared_observations, track_visibility, write_metrics_table


class TestTable:
    def test_hand_checked_table(self):
        results = {
            "3DGS": {"psnr": 15.0, "lpips": None, "abs_rel": 0.2, "geo_avg": 0.0},
            "V2G": {"psnr": (16.5, 0.25), "lpips": None, "abs_rel": 0.1, "geo_avg": 0.25},
        }
        text = metrics_table(results)
        assert text == (
            "| Method | PSNR↑ | LPIPS↓ | AbsRel↓ | Geo. Avg↑ |\n"
            "|---|:-:|:-:|:-:|:-:|\n"
            "| 3DGS | 15.00 | n/a | 0.2000 | +0.0 % |\n"
            "| V2G | **16.50 ± 0.25** | n/a | **0.1000** | **+25.0 %** |\n"
        )

    def test_columns_order_unknown_keys_ties_and_missing(self):
        results = {"a": {"custom": 1.5, "ssim": 0.9}, "b": {"ssim": 0.9}}
        text = metrics_table(results, bold_best=True)
        lines = text.splitlines()
        assert lines[0] == "| Method | SSIM↑ | custom |"
        assert lines[2] == "| a | **0.900** | 1.5000 |" and lines[3] == "| b | **0.900** | n/a |"
        assert "**" not in metrics_table(results, ["ssim"], bold_best=False)

    def test_format_cell(self):
        assert format_cell("geo_avg", -0.031) == "-3.1 %"
        assert format_cell("geo_avg", (0.1, 0.02)) == "+10.0 ± 2.0 %"
        assert format_cell("rmse", float("nan")) == "n/a"
        with pytest.raises(ConfigError, match=r"a table cell must be a number, None or \(mean, spread\)"):
            format_cell("psnr", (1.0, 2.0, 3.0))

    def test_write_and_errors(self, tmp_path):
        path = tmp_path / "out" / "metrics.md"
        text = write_metrics_table(path, {"m": {"psnr": 20.0}}, title="Demo scene, 3 views")
        assert path.read_text(encoding="utf-8") == text and text.startswith(
            "# Demo scene, 3 views\n\n| Method"
        )
        with pytest.raises(ConfigError, match="at least one method"):
            metrics_table({})


class TestTracks:
    # point 0 seen in images 0, 1, 2; point 1 in 1 and 2; point 2 only in 0; point 3 twice in image 2.
    point = torch.tensor([0, 0, 0, 1, 1, 2, 3, 3])
    image = torch.tensor([0, 1, 2, 1, 2, 0, 2, 2])
    xy = torch.arange(16, dtype=torch.float32).view(8, 2)

    def test_visibility(self):
        vis = track_visibility(self.point, self.image, 5, [2, 0])
        assert vis.tolist() == [[True, True, False, True, False], [True, False, True, False, False]]

    def test_shared_observations(self):
        pts, uv_s, uv_d = shared_observations(self.point, self.image, self.xy, 1, 2)
        assert pts.tolist() == [0, 1]
        assert uv_s.tolist() == [[2.0, 3.0], [6.0, 7.0]] and uv_d.tolist() == [[4.0, 5.0], [8.0, 9.0]]
        pts, uv_s, uv_d = shared_observations(self.point, self.image, self.xy, 2, 2)
        assert pts.tolist() == [0, 1, 3] and uv_d[2].tolist() == [12.0, 13.0]  # first row of point 3
        empty = shared_observations(self.point, self.image, self.xy, 0, 5)
        assert empty[0].numel() == 0 and empty[1].shape == (0, 2)

    def test_shape_error(self):
        with pytest.raises(ShapeError, match="must describe the same T observations"):
            shared_observations(self.point, self.image[:3], self.xy, 0, 1)
        with pytest.raises(ShapeError, match="must describe the same T observations"):
            track_visibility(self.point[None], self.image, 4, [0])


def test_import_hygiene():
    code = (
        "import sys, v2g\n"
        "assert 'v2g.eval' not in sys.modules, 'import v2g must not import v2g.eval'\n"
        "import v2g.eval\n"
        "heavy = [m for m in ('open3d', 'torchvision', 'skimage', 'scipy', 'lpips') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("module", ["v2g.eval.table", "v2g.eval.projection"])
def test_docstring_examples(module):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module), extraglobs={"torch": torch})
    assert result.attempted > 0 and result.failed == 0
