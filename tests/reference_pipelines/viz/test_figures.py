"""The figures hold the expected panels (axes, titles, colour bars) and the maps their known values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.viz.compare import write_comparison_figure
from v2g.reference_pipelines.viz.flow import flow_to_rgb, write_flow_mask_figure
from v2g.reference_pipelines.viz.maps import depth_error, write_depth_error_png, write_depth_png
from v2g.reference_pipelines.viz.views import write_view_pictures

from v2g.errors import ShapeError

H, W = 12, 16


def _titles(fig) -> list[str]:  # type: ignore[no-untyped-def]
    return [ax.get_title() for ax in fig.axes]


def _colorbars(fig) -> list[str]:  # type: ignore[no-untyped-def]
    """The labels of the colour-bar axes (matplotlib gives them the label on the y axis)."""
    return [ax.get_ylabel() for ax in fig.axes if ax.get_label() == "<colorbar>"]


def test_depth_error_known_values() -> None:
    gt = np.full((H, W), 2.0, np.float32)
    gt[0, 0] = 0.0  # no ground truth
    d = np.full((H, W), 2.5, np.float32)
    alpha = np.ones((H, W), np.float32)
    alpha[1, 1] = 0.01  # transparent render
    err = depth_error(d, gt, alpha)
    assert np.isnan(err[0, 0]) and np.isnan(err[1, 1])
    assert np.allclose(err[2:, 2:], 0.25)
    with pytest.raises(ShapeError, match="same"):
        depth_error(d[:-1], gt)


def test_comparison_figure_panels(tmp_path: Path) -> None:
    gt_depth = torch.linspace(1, 3, H * W).reshape(H, W)
    methods = {
        name: {"rgb": torch.rand(3, H, W), "depth": gt_depth * s, "alpha": torch.ones(H, W)}
        for name, s in (("baseline", 1.1), ("+V2G", 1.02))
    }
    fig = write_comparison_figure(tmp_path / "c.png", torch.rand(3, H, W), gt_depth, methods, title="demo")
    assert (tmp_path / "c.png").stat().st_size > 0
    titles = _titles(fig)
    for t in ("ground truth", "baseline", "+V2G", "depth_gt", "baseline depth", "+V2G depth"):
        assert t in titles, titles
    assert any(t.startswith("baseline error (AbsRel 0.100)") for t in titles), titles
    assert any(t.startswith("+V2G error (AbsRel 0.020)") for t in titles), titles
    # 9 cells (one empty: no error for the ground truth) + a colour bar on each of the 5 maps
    assert len(fig.axes) == 9 + 5
    assert sorted(_colorbars(fig)) == ["depth (dataset units)"] * 3 + ["|d - d_gt| / d_gt"] * 2
    cells = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert [ax.get_ylabel() for ax in cells[::3]] == ["RGB", "depth", "depth error"]


def test_comparison_figure_without_depth_gt_has_no_error_row(tmp_path: Path) -> None:
    methods = {"a": {"rgb": torch.rand(3, H, W), "depth": torch.ones(H, W)}}
    fig = write_comparison_figure(tmp_path / "c.png", torch.rand(3, H, W), None, methods)
    assert len(fig.axes) == 4 + 1  # 2 x 2 cells (no depth_gt cell) + the one depth colour bar


def test_depth_pngs_and_view_pictures(tmp_path: Path) -> None:
    d = np.linspace(1, 2, H * W, dtype=np.float32).reshape(H, W)
    write_depth_png(tmp_path / "d.png", d)
    write_depth_error_png(tmp_path / "e.png", d * 1.1, d)
    files = write_view_pictures(
        tmp_path / "v", "x", np.random.rand(3, H, W), d, None, gt_rgb=np.zeros((3, H, W)), gt_depth=d
    )
    rel = sorted(str(f.relative_to(tmp_path / "v")) for f in files)
    assert rel == ["depth/x.png", "depth_error/x.png", "gt/depth/x.png", "gt/rgb/x.png", "rgb/x.png"]
    import cv2

    for f in [tmp_path / "d.png", tmp_path / "e.png", *files]:
        img = cv2.imread(str(f))
        assert img is not None and img.ndim == 3, f
    # without ground truth: the render's pictures only
    only = write_view_pictures(tmp_path / "w", "y", np.random.rand(3, H, W), d)
    assert sorted(str(f.relative_to(tmp_path / "w")) for f in only) == ["depth/y.png", "rgb/y.png"]


def test_flow_to_rgb_colour_wheel() -> None:
    flow = np.zeros((2, 2, 2), np.float32)
    flow[0, 0, 1] = 1.0  # +x at pixel (0, 1)
    flow[0, 1, 0] = -1.0  # -x at pixel (1, 0)
    flow[1, 1, 1] = np.nan  # no value
    rgb = flow_to_rgb(flow, max_magnitude=1.0)
    assert np.allclose(rgb[0, 0], 1.0)  # zero motion: white
    assert np.allclose(rgb[1, 1], 0.6)  # no value: grey
    # opposite directions: complementary saturated colours (their sum is white-ish: 1 per channel)
    assert np.allclose(rgb[0, 1] + rgb[1, 0], 1.0, atol=1e-6) and not np.allclose(rgb[0, 1], rgb[1, 0])
    with pytest.raises(ShapeError, match="flow"):
        flow_to_rgb(np.zeros((3, 4, 4)))


def test_flow_mask_figure_panels(tmp_path: Path) -> None:
    teacher = torch.randn(2, H, W)
    fig = write_flow_mask_figure(
        tmp_path / "f.png",
        teacher,
        teacher + 0.1,
        torch.rand(H, W),
        source=torch.rand(3, H, W),
        target=torch.rand(3, H, W),
        title="pair",
    )
    titles = _titles(fig)
    assert titles[:3] == ["source frame", "target frame", titles[2]] and titles[2].startswith("teacher flow")
    for t in ("student flow (rendered depth)", "end-point error in mask", "V2G mask"):
        assert t in titles
    assert len(fig.axes) == 6 + 2 and sorted(_colorbars(fig)) == ["px", "weight"]
