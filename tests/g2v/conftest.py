"""Shared tiny fixtures for the G2V tests (random weights; nothing trained)."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("diffusers")
pytest.importorskip("transformers")


@pytest.fixture
def spec():
    from v2g.reference_pipelines.g2v.tiny import TinySpec

    return TinySpec()


def make_batch(spec, B: int = 2, seed: int = 0) -> dict:
    """Random latents, text, conditions and references of the tiny sizes."""
    g = torch.Generator().manual_seed(seed)
    F, (h, w), C = spec.latent_frames, spec.latent_hw, spec.latent_channels
    gh, gw = spec.grid_hw
    return {
        "noisy": torch.randn(B, F, C, h, w, generator=g),
        "control": torch.randn(B, F, C, h, w, generator=g),
        "text": torch.randn(B, spec.text_len, spec.text_dim, generator=g),
        "t": torch.tensor([17, 730][:B]),
        "cond": torch.rand(B, spec.frames, 4, spec.height, spec.width, generator=g) * 2 - 1,
        "dino": torch.randn(B, 2, 24, 16, generator=g),
        "coords": torch.rand(B, 2, F, gh, gw, 2, generator=g),
        "valid": torch.rand(B, 2, F, gh, gw, generator=g) > 0.3,
    }


@pytest.fixture
def batch_factory():
    return make_batch


@pytest.fixture
def batch(spec):
    return make_batch(spec)
