"""The FloVD-style FlowEncoder: Q^F (per video frame) -> S block-aligned multi-scale token features Phi_l.

Topology (after FloVD's SVD flow encoder, itself after CameraCtrl's pose encoder; reimplemented from the
description): PixelUnshuffle(8) of each frame -> 3x3 conv_in -> causal temporal compression onto the video
VAE's latent frames (frame 0 alone, then groups of 4, mean-pooled) -> S levels of residual blocks (the first
of each level after the first halves the resolution), each followed by a temporal self-attention over latent
frames at every pixel -> a 1x1 output conv per level. The paper's "spatial alignment and channel projection":
every level is resized onto the DiT token grid and projected by its own Linear into the hidden size D (the
multi-scale flow projectors). A per-level depth-gradient gate ``Phi_l <- Phi_l (1 + beta_l G^D)`` (beta_l = 0
at init) lets structural boundaries sharpen the features.

FloVD zero-initialises its output convs; here the projections get a normal init and the injection scale
gamma_l (in the blocks) starts at zero instead, so that gradients reach both factors (see docs/g2v.md,
"zero-init trap").
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from v2g.errors import ShapeError

__all__ = ["FlowEncoder", "compress_time", "level_of_block"]


def level_of_block(num_blocks: int, num_levels: int) -> list[int]:
    """Block l uses level ``min(S - 1, l S // L)``: the S levels cover the L blocks in contiguous, equal
    runs."""
    return [min(num_levels - 1, (i * num_levels) // num_blocks) for i in range(num_blocks)]


def compress_time(x: Tensor, factor: int = 4) -> Tensor:
    """Causal temporal pooling onto latent frames: (B, T, ...) with T = c k + 1 -> (B, k + 1, ...).

    Latent frame 0 is video frame 0; latent frame j >= 1 is the mean of video frames c (j - 1) + 1 .. c j, the
    grouping of CogVideoX's causal VAE.
    """
    B, T = x.shape[:2]
    if (T - 1) % factor:
        raise ShapeError(f"compress_time: expected T = {factor} k + 1 frames, got {T}.")
    rest = x[:, 1:].reshape(B, (T - 1) // factor, factor, *x.shape[2:]).mean(2)
    return torch.cat([x[:, :1], rest], dim=1)


class _ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, down: bool) -> None:
        super().__init__()
        self.skip = (
            nn.Conv2d(cin, cout, 3, stride=2 if down else 1, padding=1)
            if (down or cin != cout)
            else nn.Identity()
        )
        self.conv1 = nn.Conv2d(cout, cout, 3, padding=1)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        x = self.skip(x)
        return x + self.conv2(F.silu(self.conv1(x)))


class _TemporalAttention(nn.Module):
    """Self-attention over latent frames at every pixel, with a sinusoidal frame encoding."""

    def __init__(self, channels: int, heads: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.attn = nn.MultiheadAttention(channels, heads, batch_first=True)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        BF, C, h, w = x.shape
        B = BF // frames
        seq = x.reshape(B, frames, C, h * w).permute(0, 3, 1, 2).reshape(B * h * w, frames, C)
        pos = torch.arange(frames, device=x.device, dtype=x.dtype)[:, None]
        freq = torch.exp(torch.arange(0, C, 2, device=x.device, dtype=x.dtype) * (-math.log(10000.0) / C))
        pe = torch.zeros(frames, C, device=x.device, dtype=x.dtype)
        pe[:, 0::2] = torch.sin(pos * freq)
        pe[:, 1::2] = torch.cos(pos * freq)[:, : C // 2]
        q = self.norm(seq + pe)
        out = seq + self.attn(q, q, q, need_weights=False)[0]
        return out.reshape(B, h * w, frames, C).permute(0, 2, 3, 1).reshape(BF, C, h, w)


class FlowEncoder(nn.Module):
    """Q^F -> [Phi_1, ..., Phi_S], each (B, F h w, D) tokens in CogVideoX's (t, y, x) video-token order.

    Args:
        hidden_size: the transformer width D.
        cond_channels: channels of Q^F (4).
        channels: per-level channels (S = len(channels) levels).
        res_blocks: residual blocks per level.
        temporal_heads: heads of the temporal attention.
        downscale: PixelUnshuffle factor (8).
        temporal_compression: video frames per latent frame (4).
        gd_channel: the channel of Q^F that holds G^D (for the depth-gradient gates), or None for no gates.
    """

    def __init__(
        self,
        hidden_size: int,
        *,
        cond_channels: int = 4,
        channels: tuple[int, ...] = (320, 640, 1280, 1280),
        res_blocks: int = 2,
        temporal_heads: int = 8,
        downscale: int = 8,
        temporal_compression: int = 4,
        gd_channel: int | None = 1,
    ) -> None:
        super().__init__()
        self.cond_channels = cond_channels
        self.downscale = downscale
        self.temporal_compression = temporal_compression
        self.gd_channel = gd_channel
        self.unshuffle = nn.PixelUnshuffle(downscale)
        self.conv_in = nn.Conv2d(cond_channels * downscale * downscale, channels[0], 3, padding=1)
        self.levels = nn.ModuleList()
        self.attns = nn.ModuleList()
        self.conv_out = nn.ModuleList()
        self.proj = nn.ModuleList()
        cin = channels[0]
        for i, c in enumerate(channels):
            self.levels.append(
                nn.ModuleList(
                    _ResBlock(cin if j == 0 else c, c, down=(i > 0 and j == 0)) for j in range(res_blocks)
                )
            )
            self.attns.append(nn.ModuleList(_TemporalAttention(c, temporal_heads) for _ in range(res_blocks)))
            self.conv_out.append(nn.Conv2d(c, c, 1))
            self.proj.append(nn.Linear(c, hidden_size))
            cin = c
        # Depth-gradient gates beta_l (scaling parameters: zero at init, trained at the gate learning rate).
        self.gd_gate = nn.Parameter(torch.zeros(len(channels)))

    @property
    def num_levels(self) -> int:
        return len(self.levels)

    def forward(self, cond: Tensor, grid_hw: tuple[int, int]) -> list[Tensor]:
        """Encode a batch of clips.

        Args:
            cond: (B, T, C, H, W) Q^F per video frame, T = 4 k + 1, H and W multiples of ``downscale``.
            grid_hw: (h, w) the DiT token grid (latent size / patch size).

        Returns:
            S tensors (B, (k + 1) h w, D).

        Raises:
            ShapeError: wrong rank, channels, frame count or size.
        """
        if cond.ndim != 5 or cond.shape[2] != self.cond_channels:
            raise ShapeError(
                f"FlowEncoder: expected cond of shape (B, T, {self.cond_channels}, H, W), got {tuple(cond.shape)}."
            )
        B, T, C, H, W = cond.shape
        if H % self.downscale or W % self.downscale:
            raise ShapeError(f"FlowEncoder: expected H and W divisible by {self.downscale}, got {H}x{W}.")
        x = self.conv_in(self.unshuffle(cond.reshape(B * T, C, H, W)))
        x = compress_time(x.reshape(B, T, *x.shape[1:]), self.temporal_compression)
        frames = x.shape[1]
        x = x.reshape(B * frames, *x.shape[2:])
        gd = None
        if self.gd_channel is not None:
            g = compress_time(cond[:, :, self.gd_channel : self.gd_channel + 1], self.temporal_compression)
            gd = F.interpolate(g.reshape(B * frames, 1, H, W), size=grid_hw, mode="area")
            gd = gd.reshape(B, frames, 1, -1).permute(0, 1, 3, 2).reshape(B, -1, 1)
        feats = []
        for i in range(self.num_levels):
            for res, attn in zip(self.levels[i], self.attns[i]):
                x = attn(res(x), frames)
            y = self.conv_out[i](x)
            mode = "area" if y.shape[-1] >= grid_hw[1] else "bilinear"
            y = F.interpolate(
                y, size=grid_hw, mode=mode, **({} if mode == "area" else {"align_corners": False})
            )
            tok = (
                y.reshape(B, frames, y.shape[1], -1)
                .permute(0, 1, 3, 2)
                .reshape(B, frames * grid_hw[0] * grid_hw[1], -1)
            )
            phi = self.proj[i](tok)
            if gd is not None:
                phi = phi * (1 + self.gd_gate[i] * gd.to(phi.dtype))
            feats.append(phi)
        return feats
