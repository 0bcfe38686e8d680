"""H.264 clips decode, with the frames, size (odd sizes padded by one edge pixel) and codec browsers need."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.viz.video import read_video, write_video

from v2g.errors import ShapeError


def _frames(t: int, h: int, w: int) -> torch.Tensor:
    """Smooth moving gradients (compress well, so the decoded values stay close)."""
    y, x = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    return torch.stack([torch.stack([x, y, torch.full_like(x, 0.5)]) * 0.8 + 0.1 * k / t for k in range(t)])


@pytest.mark.parametrize("h, w", [(24, 32), (23, 31)])
def test_written_video_decodes_as_h264(tmp_path: Path, h: int, w: int) -> None:
    frames = _frames(6, h, w)
    path = write_video(tmp_path / "clip.mp4", frames, fps=8)
    decoded, meta = read_video(path)
    assert "h264" in meta["codec"] and meta["fps"] == pytest.approx(8)
    assert decoded.shape == (6, h + h % 2, w + w % 2, 3)
    ref = (frames.permute(0, 2, 3, 1).numpy() * 255).astype(np.float64)
    err = np.abs(decoded[:, :h, :w].astype(np.float64) - ref)
    assert err.mean() < 3.0, err.mean()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]  # no temporary left


def test_write_video_rejects_bad_shapes(tmp_path: Path) -> None:
    with pytest.raises(ShapeError, match=r"\(T, 3, H, W\)"):
        write_video(tmp_path / "x.mp4", torch.zeros(3, 8, 8))
    assert not (tmp_path / "x.mp4").exists()
