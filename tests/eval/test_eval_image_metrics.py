"""PSNR, SSIM and the rendering-metrics entry point (LPIPS reported as unavailable without weights)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from v2g.errors import ConfigError, ShapeError
from v2g.eval import LPIPS, load_lpips_or_reason, psnr, rendering_metrics, ssim


def test_psnr_known_answer_per_image():
    gt = torch.full((2, 3, 8, 8), 0.5)
    pred = gt.clone()
    pred[0] += 0.1  # MSE 0.01 -> 20 dB
    pred[1, :, :4] += 0.1  # MSE 0.005 -> 23.0103 dB
    out = psnr(pred, gt)
    assert out[0].item() == pytest.approx(20.0, abs=1e-5)
    assert out[1].item() == pytest.approx(10 * math.log10(1 / 0.005), abs=1e-5)
    assert math.isinf(psnr(gt, gt)[0].item())


def test_ssim_matches_skimage_valid_mode():
    rng = np.random.default_rng(0)
    gt = rng.random((2, 3, 32, 40))
    pred = np.clip(gt + 0.1 * rng.standard_normal(gt.shape), 0, 1)
    ours = ssim(torch.from_numpy(pred), torch.from_numpy(gt))
    for b in range(2):
        ref = structural_similarity(
            pred[b],
            gt[b],
            channel_axis=0,
            gaussian_weights=True,
            sigma=1.5,
            use_sample_covariance=False,
            data_range=1.0,
        )
        assert ours[b].item() == pytest.approx(ref, abs=1e-6)
    ours32 = ssim(torch.from_numpy(pred).float(), torch.from_numpy(gt).float())  # the float32 fast path
    assert ours32.dtype == torch.float64 and torch.allclose(ours32, ours, atol=1e-5)


def test_ssim_identical_and_same_padding():
    x = torch.rand(1, 3, 16, 16)
    assert ssim(x, x).item() == pytest.approx(1.0, abs=1e-9)
    assert ssim(x, x, padding="same").item() == pytest.approx(1.0, abs=1e-9)
    y = (x + 0.2).clamp(0, 1)
    assert ssim(x, y, padding="same").item() != pytest.approx(ssim(x, y).item(), abs=1e-6)


def test_shape_errors():
    with pytest.raises(ShapeError, match=r"psnr: expected pred and target of the same shape \(B, 3, H, W\)"):
        psnr(torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 9))
    with pytest.raises(ShapeError, match="at least 11x11"):
        ssim(torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8))


def test_rendering_metrics_without_lpips_reports_unavailable():
    x = torch.rand(2, 3, 16, 16)
    y = (x + 0.05).clamp(0, 1)
    out = rendering_metrics(x, y)
    assert out["lpips"] is None and "no LPIPS weights" in out["lpips_unavailable"]
    assert out["psnr"] == pytest.approx(psnr(x, y).mean().item()) and out["num_images"] == 2
    out2 = rendering_metrics(x, y, lpips_unavailable_reason="LPIPS backbone weights not found at '/x'")
    assert out2["lpips_unavailable"] == "LPIPS backbone weights not found at '/x'"


def test_rendering_metrics_with_lpips_model():
    torch.manual_seed(0)
    model = LPIPS("alex")
    for lin in model.lins:
        lin.weight.abs_()
    x = torch.rand(1, 3, 64, 64)
    y = (x + 0.1).clamp(0, 1)
    out = rendering_metrics(x, y, lpips_model=model)
    assert out["lpips_unavailable"] is None
    assert out["lpips"] == pytest.approx(model(x, y).item()) and out["lpips"] > 0


def test_lpips_unavailable_flow(tmp_path):
    model, reason = load_lpips_or_reason(None, tmp_path / "lin.pth")
    assert model is None and "missing: backbone_path" in reason
    model, reason = load_lpips_or_reason(tmp_path / "none.pth", tmp_path / "lin.pth")
    assert model is None and "not found" in reason
    x = torch.rand(1, 3, 16, 16)
    out = rendering_metrics(x, x, lpips_model=model, lpips_unavailable_reason=reason)
    assert out["lpips"] is None and out["lpips_unavailable"] == reason
    bad = tmp_path / "bad.pth"
    torch.save({"x": torch.ones(1)}, bad)
    with pytest.raises(ConfigError, match="has no 'features"):
        load_lpips_or_reason(bad, bad)  # a wrong file is an error to fix, not "unavailable"
