"""L_photo = 0.8 L1 + 0.2 (1 - SSIM), checked against scikit-image's SSIM and by hand; PSNR known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kornia.losses import ssim_loss
from kornia.metrics import ssim as kornia_ssim
from skimage.metrics import structural_similarity
from v2g.reference_pipelines.gs.photometric import l1, photometric_loss, psnr

from v2g.errors import ShapeError


def _images() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    a = torch.rand(2, 3, 24, 32, generator=g, dtype=torch.float64)
    b = (a + 0.1 * torch.randn(2, 3, 24, 32, generator=g, dtype=torch.float64)).clamp(0, 1)
    return a, b


def test_identical_images_give_zero_loss() -> None:
    a, _ = _images()
    assert float(photometric_loss(a, a)) == pytest.approx(0.0, abs=1e-6)


def test_loss_is_the_paper_formula_not_kornias_half() -> None:
    a, b = _images()
    expected = 0.8 * (a - b).abs().mean() + 0.2 * (1 - kornia_ssim(a, b, 11).mean())
    torch.testing.assert_close(photometric_loss(a, b), expected)
    # kornia's ssim_loss is (1 - SSIM) / 2: the 0.2 (1 - SSIM) term is 0.4 * ssim_loss
    torch.testing.assert_close(photometric_loss(a, b) - 0.8 * l1(a, b), 0.4 * ssim_loss(a, b, 11))
    torch.testing.assert_close(photometric_loss(a, b, lambda_ssim=0.0), l1(a, b))


def test_ssim_map_matches_scikit_image_in_the_interior() -> None:
    a, b = _images()
    ours = kornia_ssim(a, b, 11, eps=0.0)[0].permute(1, 2, 0).numpy()
    _, ref = structural_similarity(
        a[0].permute(1, 2, 0).numpy(),
        b[0].permute(1, 2, 0).numpy(),
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
        channel_axis=2,
        full=True,
    )
    np.testing.assert_allclose(ours[5:-5, 5:-5], ref[5:-5, 5:-5], atol=1e-6)


def test_psnr_known_answer() -> None:
    a = torch.full((1, 3, 4, 4), 0.5)
    assert float(psnr(a + 0.1, a)) == pytest.approx(20.0, abs=1e-4)
    assert float(psnr(torch.full_like(a, 3.0), torch.ones_like(a))) > 90  # clamped to [0, 1] first


def test_shape_errors() -> None:
    a, _ = _images()
    with pytest.raises(ShapeError, match=r"photometric_loss: expected pred and target of the same shape"):
        photometric_loss(a, a[:, :, :10])
    with pytest.raises(ShapeError, match=r"psnr: expected .* \(B, 3, H, W\)"):
        psnr(a[:, :1], a[:, :1])
