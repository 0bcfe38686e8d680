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


@pytest.fixture(scope="module")
def tiny_folders(tmp_path_factory):
    """Local folders laid out like CogVideoX-5B-I2V (transformer/ vae/ scheduler/ text_encoder/ tokenizer/), a
    DINOv2
    folder and a G2V checkpoint, all tiny and random: the real loading code paths, offline."""
    import transformers
    from tokenizers import Tokenizer, models, pre_tokenizers
    from v2g.reference_pipelines.g2v.config import G2VConfig
    from v2g.reference_pipelines.g2v.model import G2VModel
    from v2g.reference_pipelines.g2v.tiny import (
        TinySpec,
        tiny_dino,
        tiny_scheduler,
        tiny_transformer,
        tiny_vae,
    )

    d = tmp_path_factory.mktemp("g2v_folders")
    spec = TinySpec()
    vocab = {"<pad>": 0, "</s>": 1, "<unk>": 2, "a": 3, "room": 4}
    tk = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tk.pre_tokenizer = pre_tokenizers.Whitespace()
    transformers.PreTrainedTokenizerFast(
        tokenizer_object=tk, pad_token="<pad>", eos_token="</s>", unk_token="<unk>"
    ).save_pretrained(d / "base" / "tokenizer")
    torch.manual_seed(0)
    t5 = transformers.T5Config(
        vocab_size=8, d_model=spec.text_dim, d_kv=8, d_ff=32, num_layers=1, num_heads=2
    )
    transformers.T5EncoderModel(t5).save_pretrained(d / "base" / "text_encoder")
    tiny_transformer(spec, seed=4).save_pretrained(d / "base" / "transformer")
    tiny_vae(spec).save_pretrained(d / "base" / "vae")
    tiny_scheduler().save_pretrained(d / "base" / "scheduler")
    tiny_dino().save_pretrained(d / "dino")
    model = G2VModel(tiny_transformer(spec, seed=4), G2VConfig.tiny())
    with torch.no_grad():
        for blk in model.transformer.transformer_blocks:
            blk.flow_gamma.fill_(0.1)
            blk.ref_gate.fill_(0.1)
    model.save_g2v(d / "g2v.safetensors")
    return d
