"""Every remaining public-boundary raise of the G2V package, with its message."""

from __future__ import annotations

import argparse

import pytest
import torch
from v2g.reference_pipelines.g2v.config import G2VConfig, G2VTrainConfig

from v2g.errors import ConfigError, MissingWeightsError, ShapeError


def test_g2v_config_errors() -> None:
    with pytest.raises(ConfigError, match="cond_channels must be >= 1"):
        G2VConfig(cond_channels=0)
    with pytest.raises(ConfigError, match="non-empty tuple of positive ints"):
        G2VConfig(flow_channels=())
    with pytest.raises(ConfigError, match="divisible by flow_temporal_heads"):
        G2VConfig(flow_channels=(10,), flow_temporal_heads=4)
    with pytest.raises(ConfigError, match="ref_every must be >= 1"):
        G2VConfig(ref_every=0)
    with pytest.raises(ConfigError, match="ref_attn_init must be"):
        G2VConfig(ref_attn_init="zeros")
    with pytest.raises(ConfigError, match="ref_sigma and depth_rel_scale must be > 0"):
        G2VConfig(ref_sigma=0.0)
    with pytest.raises(ConfigError, match="unknown fields"):
        G2VConfig.from_json('{"bogus": 1}')
    assert G2VConfig.from_json(G2VConfig.tiny().to_json()) == G2VConfig.tiny()
    with pytest.raises(ConfigError, match="stage steps must be >= 0"):
        G2VTrainConfig(stage1_steps=-1)
    with pytest.raises(ConfigError, match="must be >= 1"):
        G2VTrainConfig(effective_batch=0)
    with pytest.raises(ConfigError, match="text_dropout must be in"):
        G2VTrainConfig(text_dropout=1.0)


def test_encoder_shape_errors() -> None:
    from v2g.reference_pipelines.g2v.flow_encoder import FlowEncoder, compress_time, level_of_block
    from v2g.reference_pipelines.g2v.ref_attention import flow_attention_bias

    assert level_of_block(42, 4) == [0] * 11 + [1] * 10 + [2] * 11 + [3] * 10
    with pytest.raises(ShapeError, match="T = 4 k \\+ 1"):
        compress_time(torch.zeros(1, 8, 2))
    enc = FlowEncoder(8, channels=(4,), res_blocks=1, temporal_heads=2)
    with pytest.raises(ShapeError, match="expected cond of shape"):
        enc(torch.zeros(1, 5, 3, 16, 16), (1, 1))
    with pytest.raises(ShapeError, match="divisible by 8"):
        enc(torch.zeros(1, 5, 4, 12, 16), (1, 1))
    with pytest.raises(ShapeError, match="flow_attention_bias: expected coords"):
        flow_attention_bias(
            torch.zeros(1, 2, 3, 4, 4, 2), torch.zeros(1, 2, 3, 4, 5, dtype=torch.bool), (2, 2), 1.0
        )


def test_flow_bias_known_values() -> None:
    from v2g.reference_pipelines.g2v.ref_attention import flow_attention_bias, reference_weights

    coords = torch.tensor([0.25, 0.5]).view(1, 1, 1, 1, 1, 2)  # x = 0.25 W, y = 0.5 H on a 2x4 reference grid
    bias = flow_attention_bias(coords, torch.ones(1, 1, 1, 1, 1, dtype=torch.bool), (2, 4), sigma=1.0)
    # the correspondence sits at cell coordinates (1.0, 1.0); cell centres are at (x + 0.5, y + 0.5)
    g = torch.tensor([[(x + 0.5, y + 0.5) for x in range(4)] for y in range(2)]).view(-1, 2)
    expect = -((g - torch.tensor([1.0, 1.0])) ** 2).sum(-1) / 2
    torch.testing.assert_close(bias.view(-1), expect)
    zero = flow_attention_bias(coords, torch.zeros(1, 1, 1, 1, 1, dtype=torch.bool), (2, 4), sigma=1.0)
    assert torch.all(zero == 0)
    w = reference_weights(13, 2)
    assert w.shape == (26, 2) and w[0].tolist() == [1.0, 0.0] and w[-1].tolist() == [0.0, 1.0]
    torch.testing.assert_close(w[12], torch.tensor([0.5, 0.5]))


def test_reference_and_depth_encoder_errors(spec) -> None:
    from v2g.reference_pipelines.g2v.mono_depth import TransformersDepthProvider
    from v2g.reference_pipelines.g2v.ref_attention import DinoReferenceEncoder
    from v2g.reference_pipelines.g2v.tiny import tiny_depth_model, tiny_dino

    enc = DinoReferenceEncoder(tiny_dino(), image_hw=(56, 84))
    with pytest.raises(ShapeError, match="expected images of shape \\(B, R, 3, H, W\\)"):
        enc(torch.rand(2, 3, 56, 84))
    enc.skip_tokens = 5  # as if a register model were configured for a plain one
    with pytest.raises(ShapeError, match="patch tokens, expected 24"):
        enc(torch.rand(1, 2, 3, 56, 84))
    with pytest.raises(ShapeError, match="TransformersDepthProvider: expected images"):
        TransformersDepthProvider(tiny_depth_model(), input_size=56)(torch.rand(1, 1, 56, 56))


def test_loading_errors(spec, tmp_path, tiny_folders, monkeypatch) -> None:
    from v2g.reference_pipelines.g2v import restorer as rmod
    from v2g.reference_pipelines.g2v.build_dataset import build_clip, build_dataset
    from v2g.reference_pipelines.g2v.pipeline import G2VPipeline
    from v2g.reference_pipelines.g2v.tiny import shift_teacher, tiny_pipeline
    from v2g.reference_pipelines.g2v.train import _build

    import v2g

    with pytest.raises(MissingWeightsError, match="TransformersCaptioner: no model"):
        rmod.TransformersCaptioner(tmp_path)
    with pytest.raises(MissingWeightsError, match="lacks vae/ or text_encoder/"):
        rmod.load_components(str(tmp_path), str(tiny_folders / "dino"), None, None, teacher=shift_teacher)
    monkeypatch.delattr(v2g, "DISTeacher")
    with pytest.raises(MissingWeightsError, match="v2g.DISTeacher is unavailable"):
        rmod.default_teacher()
    monkeypatch.undo()
    args = argparse.Namespace(tiny=False, base=str(tmp_path), init_g2v=None, seed=0)
    with pytest.raises(MissingWeightsError, match="not a local CogVideoX-5B-I2V diffusers folder"):
        _build(args, torch.bfloat16)
    # a DINOv2 of another width than the checkpoint expects
    import transformers

    wide = transformers.Dinov2Model(
        transformers.Dinov2Config(
            hidden_size=24, num_hidden_layers=1, num_attention_heads=2, patch_size=14, image_size=56
        )
    )
    wide.save_pretrained(tmp_path / "dino24")
    with pytest.raises(MissingWeightsError, match="expects DINOv2 width 16"):
        G2VPipeline.from_pretrained(
            tiny_folders / "base",
            tiny_folders / "g2v.safetensors",
            tmp_path / "dino24",
            teacher=shift_teacher,
            device="cpu",
            dtype=torch.float32,
        )
    pipe = tiny_pipeline(spec, with_depth=False)
    with pytest.raises(MissingWeightsError, match="no raw clips"):
        build_dataset(pipe, [], tmp_path / "out")
    pipe.encode_prompt = None
    T, H, W = spec.frames, spec.height, spec.width
    raw = {
        "rendered": torch.rand(T, 3, H, W),
        "real": torch.rand(T, 3, H, W),
        "depths": torch.ones(T, 1, H, W),
        "K": torch.eye(3).expand(T, 3, 3).clone(),
        "w2c": torch.eye(4).expand(T, 4, 4).clone(),
    }
    with pytest.raises(MissingWeightsError, match="has no text encoder"):
        build_clip(pipe, raw)


def test_dataset_errors(tmp_path) -> None:
    import json

    from v2g.reference_pipelines.g2v.data import G2VClipDataset, ShardWriter

    (tmp_path / "index.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ConfigError, match="has format 'other'"):
        G2VClipDataset(tmp_path)
    with pytest.raises(MissingWeightsError, match="no index.json"):
        G2VClipDataset(tmp_path / "empty")
    t = {k: torch.zeros(2) for k in ("cond", "dino", "coords", "valid", "prompt_embeds")}
    t["target_latents"], t["control_latents"] = torch.zeros(3, 4, 2, 2), torch.zeros(2, 4, 2, 2)
    w = ShardWriter(tmp_path / "w")
    with pytest.raises(ShapeError, match="target_latents .* and control_latents .* differ"):
        w.add("c", t, {})
    with pytest.raises(ShapeError, match="lacks"):
        w.add("c", {"cond": torch.zeros(1)}, {})
    t["control_latents"] = torch.full((3, 4, 2, 2), float("inf"))
    with pytest.raises(ShapeError, match="non-finite values in \\['control_latents'\\]"):
        w.add("c", t, {})
    t["control_latents"] = torch.zeros(3, 4, 2, 2)
    with pytest.raises(ConfigError, match="clip id 'a/b'"):
        w.add("a/b", t, {})
    with pytest.raises(MissingWeightsError, match="no clips were added"):
        w.close(ref_grid=(1, 1), frames=1, size=(2, 2))
    with pytest.raises(ConfigError, match="clips_per_shard must be >= 1"):
        ShardWriter(tmp_path / "w", clips_per_shard=0)
