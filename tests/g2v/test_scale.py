"""Precision, memory plan and launch configuration of G2V training at scale, checked on the tiny model."""

from __future__ import annotations

import copy
import json

import pytest
import torch
import torch.nn.functional as F
from v2g.reference_pipelines.g2v import ref_attention
from v2g.reference_pipelines.g2v.config import G2VConfig, G2VTrainConfig
from v2g.reference_pipelines.g2v.data import G2VClipDataset, collate_clips
from v2g.reference_pipelines.g2v.distributed import AUTO_KEYS, config_path, resolve_deepspeed_config
from v2g.reference_pipelines.g2v.memory import memory_plan
from v2g.reference_pipelines.g2v.model import G2VModel
from v2g.reference_pipelines.g2v.tiny import tiny_scheduler, tiny_transformer
from v2g.reference_pipelines.g2v.train import _cast_for_training, diffusion_loss, load_base, make_tiny_dataset

from v2g.errors import ConfigError, MissingWeightsError


def test_frozen_base_loads_in_bf16(tiny_folders) -> None:
    tr, sched = load_base(tiny_folders / "base", torch.bfloat16)  # the folder holds FP32 weights
    assert {p.dtype for p in tr.parameters()} == {torch.bfloat16}
    assert sched.config.prediction_type == "v_prediction"
    with pytest.raises(MissingWeightsError, match="pass --base PATH"):
        load_base(tiny_folders / "nope", torch.bfloat16)


@pytest.mark.parametrize("stage", [1, 2])
def test_memory_plan_matches_the_tensors_of_a_training_step(tmp_path, stage) -> None:
    model = G2VModel(tiny_transformer(seed=0), G2VConfig.tiny())
    groups = model.set_stage(stage)
    _cast_for_training(model, torch.bfloat16)
    opt = torch.optim.AdamW(groups)
    ds = G2VClipDataset(make_tiny_dataset(tmp_path, n_clips=2).parent)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = diffusion_loss(
            model, tiny_scheduler(), collate_clips([ds[0], ds[1]]), ds.ref_grid, seed=0, step=0
        )
    loss.backward()
    opt.step()
    plan = memory_plan(model, stage, frozen_dtype=torch.bfloat16)

    def nbytes(ts):
        return sum(t.numel() * t.element_size() for t in ts)

    frozen = [p for p in model.parameters() if not p.requires_grad]
    train = [p for p in model.parameters() if p.requires_grad]
    assert {p.dtype for p in frozen} == {torch.bfloat16} and {p.dtype for p in train} == {torch.float32}
    assert plan.frozen_bytes == nbytes(frozen) and plan.trainable_bytes == nbytes(train)
    assert plan.gradient_bytes == nbytes(p.grad for p in train)
    assert plan.optimizer_bytes == nbytes(v for s in opt.state.values() for k, v in s.items() if k != "step")
    assert (plan.groups["backbone"] > 0) == (stage == 2)
    z = memory_plan(model, stage, zero_stage=2, world_size=2)
    assert z.optimizer_bytes == plan.optimizer_bytes // 2 and z.gradient_bytes == plan.gradient_bytes // 2
    with pytest.raises(ConfigError, match="zero_stage 0 or 2"):
        memory_plan(model, stage, zero_stage=3)


def test_attention_bias_one_precision_in_training_and_inference(spec, batch, monkeypatch) -> None:
    model = G2VModel(tiny_transformer(spec), G2VConfig.tiny())
    with torch.no_grad():
        for blk in model.transformer.transformer_blocks:
            blk.ref_gate.fill_(0.5)
    args = (spec.grid_hw, batch["dino"], (4, 6), batch["coords"], batch["valid"])
    ctx_train = model.build_context(batch["cond"], *args)
    bf16 = copy.deepcopy(model).to(torch.bfloat16)
    ctx_infer = bf16.build_context(batch["cond"].bfloat16(), *args[:1], batch["dino"].bfloat16(), *args[2:])
    assert ctx_train.ref_bias.dtype == ctx_infer.ref_bias.dtype == torch.float32
    assert torch.equal(ctx_train.ref_bias, ctx_infer.ref_bias)
    seen: list[tuple[torch.dtype, torch.dtype | None]] = []
    sdpa = F.scaled_dot_product_attention

    def spy(q, k, v, attn_mask=None, **kw):
        seen.append((q.dtype, None if attn_mask is None else attn_mask.dtype))
        return sdpa(q, k, v, attn_mask=attn_mask, **kw)

    monkeypatch.setattr(ref_attention.F, "scaled_dot_product_attention", spy)
    x = torch.randn(2, 48, 32)
    blk = model.transformer.transformer_blocks[0]
    with torch.autocast("cpu", dtype=torch.bfloat16):  # training: FP32 weights under autocast
        blk.ref_attn(
            blk.norm_cross(x),
            model.ref_proj(batch["dino"]),
            ctx_train.ref_weights,
            blk.alpha_local,
            ctx_train.ref_bias,
        )
    train_seen, seen[:] = list(seen), []
    bblk = bf16.transformer.transformer_blocks[0]  # inference: bf16 weights
    bblk.ref_attn(
        bblk.norm_cross(x.bfloat16()),
        bf16.ref_proj(batch["dino"].bfloat16()),
        ctx_infer.ref_weights,
        bblk.alpha_local,
        ctx_infer.ref_bias,
    )
    assert train_seen == seen and {m for _, m in seen if m is not None} == {torch.bfloat16}
    assert {q for q, _ in seen} == {torch.bfloat16}


def test_deepspeed_config_is_packaged_and_auto() -> None:
    path = config_path("deepspeed_zero2.json")
    raw = json.loads(path.read_text())
    assert all(raw[k] == "auto" for k in AUTO_KEYS) and raw["zero_optimization"]["stage"] == 2
    tc = G2VTrainConfig()
    for world, micro in ((2, 1), (4, 2), (8, 1)):
        acc = tc.accumulation_steps(world) if micro == 1 else tc.effective_batch // (world * micro)
        cfg = resolve_deepspeed_config(
            path,
            micro_batch=micro,
            accumulation=acc,
            world_size=world,
            max_grad_norm=tc.max_grad_norm,
            mixed_precision="bf16",
        )
        assert (
            cfg["train_batch_size"]
            == tc.effective_batch
            == world * micro * cfg["gradient_accumulation_steps"]
        )
        assert cfg["gradient_clipping"] == 1.0 and cfg["bf16"]["enabled"] is True
    with pytest.raises(ConfigError, match='write "auto" there'):
        resolve_deepspeed_config(
            raw | {"gradient_accumulation_steps": 4},
            micro_batch=1,
            accumulation=2,
            world_size=4,
            max_grad_norm=1.0,
            mixed_precision="bf16",
        )
    with pytest.raises(ConfigError, match="no packaged configuration"):
        config_path("zero3.json")
    import yaml

    ds_yaml = yaml.safe_load(config_path("accelerate_deepspeed_zero2.yaml").read_text())
    assert (
        ds_yaml["distributed_type"] == "DEEPSPEED"
        and "deepspeed_config_file" not in ds_yaml["deepspeed_config"]
    )
    ddp = yaml.safe_load(config_path("accelerate_ddp.yaml").read_text())
    assert ddp["distributed_type"] == "MULTI_GPU" and ddp["mixed_precision"] == "bf16"


@pytest.mark.parametrize("world", [1, 2, 4, 8])
def test_deepspeed_accepts_the_resolved_config(world, monkeypatch) -> None:
    """DeepSpeed's own config parser (schema, batch arithmetic, ZeRO and precision sections) on the resolved file,
    at the world size it would see inside a launch of ``world`` ranks."""
    ds_config = pytest.importorskip("deepspeed.runtime.config")
    monkeypatch.setattr(ds_config.dist, "get_rank", lambda *a, **k: 0)
    monkeypatch.setattr(ds_config.dist, "get_world_size", lambda *a, **k: world)
    acc = G2VTrainConfig().accumulation_steps(world)
    cfg = resolve_deepspeed_config(
        config_path("deepspeed_zero2.json"),
        micro_batch=1,
        accumulation=acc,
        world_size=world,
        max_grad_norm=1.0,
        mixed_precision="bf16",
    )
    parsed = ds_config.DeepSpeedConfig(cfg)
    assert (
        parsed.world_size == world
        and parsed.train_batch_size == 8
        and parsed.gradient_accumulation_steps == acc
    )
    assert (
        parsed.zero_optimization_stage == 2
        and parsed.gradient_clipping == 1.0
        and parsed.bfloat16_config.enabled
    )
    bad = cfg | {"train_batch_size": 16}  # what a hard-coded file would have done on another GPU count
    with pytest.raises(AssertionError, match="train_batch_size is not equal"):
        ds_config.DeepSpeedConfig(bad)
