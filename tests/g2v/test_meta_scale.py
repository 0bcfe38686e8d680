"""CogVideoX-5B-I2V at its real size, without weights: built on the meta device from diffusers' configuration,
G2V injected, a forward (and a backward) at the real shapes, parameter counts per stage and the memory plan."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.g2v.config import COGVIDEOX_5B_I2V_TRANSFORMER, G2VConfig
from v2g.reference_pipelines.g2v.memory import memory_plan
from v2g.reference_pipelines.g2v.model import G2VModel
from v2g.reference_pipelines.g2v.pipeline import rotary_embedding

D, L, HEAD = 3072, 42, 64


def _flow_encoder_count(cfg: G2VConfig, hidden: int) -> int:
    """FlowEncoder parameters from its topology (flow_encoder.py), written out independently."""
    n = cfg.cond_channels * cfg.flow_downscale**2 * cfg.flow_channels[0] * 9 + cfg.flow_channels[0]
    cin = cfg.flow_channels[0]
    for i, c in enumerate(cfg.flow_channels):
        for j in range(cfg.flow_res_blocks):
            ci = cin if j == 0 else c
            if (i > 0 and j == 0) or ci != c:
                n += ci * c * 9 + c  # skip conv
            n += 2 * (c * c * 9 + c)  # conv1, conv2
            n += 2 * c + 4 * c * c + 4 * c  # LayerNorm + MultiheadAttention (in_proj 3c x c, out_proj c x c)
        n += c * c + c + c * hidden + hidden  # conv_out 1x1, the level's projection to D
        cin = c
    return n + len(cfg.flow_channels)  # depth-gradient gates beta_l


def _meta_model() -> G2VModel:
    diffusers = pytest.importorskip("diffusers")
    with torch.device("meta"):
        tr = diffusers.CogVideoXTransformer3DModel(**COGVIDEOX_5B_I2V_TRANSFORMER)
        return G2VModel(tr, G2VConfig.cogvideox_5b_i2v())


def test_config_matches_the_diffusers_defaults_it_overrides() -> None:
    diffusers = pytest.importorskip("diffusers")
    import inspect

    params = inspect.signature(diffusers.CogVideoXTransformer3DModel.__init__).parameters
    assert set(COGVIDEOX_5B_I2V_TRANSFORMER) <= set(params)
    # the values that make it 5B-I2V rather than the class defaults (2B, text-to-video)
    c = COGVIDEOX_5B_I2V_TRANSFORMER
    assert (c["num_attention_heads"], c["num_layers"], c["in_channels"], c["out_channels"]) == (
        48,
        42,
        32,
        16,
    )
    assert c["use_learned_positional_embeddings"] and c["use_rotary_positional_embeddings"]


def test_real_shapes_forward_and_counts_on_meta() -> None:
    model = _meta_model()
    cfg = model.config
    base = sum(
        p.numel() for n, p in model.transformer.named_parameters() if not model._is_new("transformer." + n)
    )
    attn1 = 4 * (D * D + D) + 2 * 2 * HEAD  # q, k, v, out (with bias) + per-head q/k LayerNorms
    gates = 2 * D + 2  # flow_gamma, ref_gate (per channel), alpha_local, alpha_conf
    ref_proj = cfg.dino_dim * D + D + 2 * D
    flow = _flow_encoder_count(cfg, D)
    stage1 = flow + ref_proj + L * gates
    stage2 = stage1 + L * (attn1 + 2 * D)  # + every attn1 and norm_cross
    ref_copies = L * attn1  # frozen shared cross-attention projections (copied from attn1)
    new = sum(p.numel() for n, p in model.named_parameters() if model._is_new(n))
    assert new == flow + ref_proj + L * (gates + 2 * D + attn1)
    assert abs(base / 1e9 - 5.57) < 0.05 and abs(new / 1e9 - 1.80) < 0.01
    plans = {s: memory_plan(model, s) for s in (1, 2)}
    assert plans[1].trainable_params == stage1 and plans[2].trainable_params == stage2
    assert plans[1].frozen_params + stage1 == base + new == plans[2].frozen_params + stage2
    assert abs(stage1 / 1e6 - 209.5) < 0.1 and abs(stage2 / 1e9 - 1.80) < 0.01 and ref_copies > 1.5e9
    _real_shapes_forward(model)


def _real_shapes_forward(model: G2VModel) -> torch.Tensor:
    """Stage 2 and one forward at 49 frames, 480x720 (latents 13x60x90, a 30x45 token grid, DINOv2-L refs)."""
    groups = model.set_stage(2)
    assert sum(len(g["params"]) for g in groups) == sum(p.requires_grad for p in model.parameters())
    with torch.device("meta"):
        noisy, control = torch.randn(1, 13, 16, 60, 90), torch.randn(1, 13, 16, 60, 90)
        text, t = torch.randn(1, 226, 4096), torch.tensor([500])
        cond, dino = torch.rand(1, 49, 4, 480, 720), torch.randn(1, 2, 1350, 1024)
        coords, valid = torch.rand(1, 2, 13, 30, 45, 2), torch.ones(1, 2, 13, 30, 45, dtype=torch.bool)
    ctx = model.build_context(cond, (30, 45), dino, (30, 45), coords, valid)
    assert ctx.ref_bias.shape == (1, 2, 17550, 1350) and ctx.ref_bias.dtype == torch.float32
    rope = rotary_embedding(model.transformer.config, 13, (60, 90), device="meta")
    out = model(noisy, control, text, t, ctx, rope)
    assert out.shape == (1, 13, 16, 60, 90) and out.device.type == "meta"
    return out


@pytest.mark.slow
def test_every_trainable_parameter_gets_a_gradient_on_meta() -> None:
    model = _meta_model()
    out = _real_shapes_forward(model)
    out.float().square().mean().backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing and sum(p.requires_grad for p in model.parameters()) > 0
