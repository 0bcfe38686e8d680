"""G2VModel: equality with the base at init, stage parameter groups, checkpoints, gradients under
checkpointing."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.g2v.config import G2VConfig
from v2g.reference_pipelines.g2v.model import G2VModel
from v2g.reference_pipelines.g2v.tiny import tiny_transformer

from v2g.errors import ConfigError, MissingWeightsError, ShapeError


def _rope(spec, tr):
    from v2g.reference_pipelines.g2v.pipeline import rotary_embedding

    return rotary_embedding(tr.config, spec.latent_frames, spec.latent_hw)


def _ctx(model, spec, b):
    return model.build_context(b["cond"], spec.grid_hw, b["dino"], (4, 6), b["coords"], b["valid"])


def _forward(model, spec, b, ctx):
    return model(b["noisy"], b["control"], b["text"], b["t"], ctx, _rope(spec, model.transformer))


def test_equals_base_at_init_exactly(spec, batch) -> None:
    tr = tiny_transformer(spec, seed=3)
    rope = _rope(spec, tr)
    x = torch.cat([batch["noisy"], batch["control"]], 2)
    with torch.no_grad():
        base = tr(
            hidden_states=x,
            encoder_hidden_states=batch["text"],
            timestep=batch["t"],
            image_rotary_emb=rope,
            return_dict=False,
        )[0]
        model = G2VModel(tr, G2VConfig.tiny())
        out = _forward(model, spec, batch, _ctx(model, spec, batch))
    assert torch.equal(out, base)
    # ... and the conditions do matter once the gates open
    with torch.no_grad():
        for blk in model.transformer.transformer_blocks:
            blk.flow_gamma.fill_(0.5)
            blk.ref_gate.fill_(0.5)
        out2 = _forward(model, spec, batch, _ctx(model, spec, batch))
    assert (out2 - base).abs().max() > 1e-4


def test_base_keys_unchanged(spec) -> None:
    tr = tiny_transformer(spec)
    keys = set(tr.state_dict())
    model = G2VModel(tr, G2VConfig.tiny())
    new = {k[len("transformer.") :] for k in model.state_dict() if k.startswith("transformer.")}
    assert keys <= new
    extra = sorted(new - keys)
    assert extra and all(
        any(s in k for s in ("flow_gamma", "norm_cross", "ref_attn", "alpha_local", "alpha_conf", "ref_gate"))
        for k in extra
    )


def _expected_group(name: str, stage: int) -> str:
    """An independent statement of appendix A's groups, by name."""
    leaf = name.rsplit(".", 1)[-1]
    if leaf in ("flow_gamma", "alpha_local", "alpha_conf", "ref_gate", "gd_gate"):
        return "gate"
    if name.startswith(("flow_encoder.", "ref_proj.")):
        return "cond"
    if ".ref_attn." in name:
        return "frozen"
    if ".norm_cross." in name or ".attn1." in name:
        return "backbone" if stage == 2 else "frozen"
    return "frozen"


@pytest.mark.parametrize("stage", [1, 2])
def test_stage_trains_exactly_its_groups(spec, stage, batch_factory) -> None:
    torch.manual_seed(0)
    model = G2VModel(tiny_transformer(spec), G2VConfig.tiny())
    groups = model.set_stage(stage, lr=1e-3, lr_gate=1e-2)
    by_group = {g["name"]: {id(p) for p in g["params"]} for g in groups}
    assert {g["name"]: g["lr"] for g in groups} == (
        {"gate": 1e-2, "cond": 1e-3} | ({"backbone": 1e-3} if stage == 2 else {})
    )
    assert next(g for g in groups if g["name"] == "gate")["weight_decay"] == 0.0
    names = dict(model.named_parameters())
    for n, p in names.items():
        exp = _expected_group(n, stage)
        assert p.requires_grad == (exp != "frozen"), n
        if exp != "frozen":
            assert id(p) in by_group[exp], n
    before = {n: p.detach().clone() for n, p in names.items()}
    opt = torch.optim.AdamW(groups)
    for i in range(3):
        b = batch_factory(spec, seed=i)
        out = _forward(model, spec, b, _ctx(model, spec, b))
        opt.zero_grad()
        out.pow(2).mean().backward()
        opt.step()
    for n, p in names.items():
        changed = not torch.equal(p.detach(), before[n])
        assert changed == (_expected_group(n, stage) != "frozen"), n


def test_set_stage_error(spec) -> None:
    model = G2VModel(tiny_transformer(spec), G2VConfig.tiny())
    with pytest.raises(ConfigError, match="stage must be 1 or 2"):
        model.set_stage(3)


def test_checkpoint_round_trip(spec, batch, tmp_path) -> None:
    model = G2VModel(tiny_transformer(spec, seed=5), G2VConfig.tiny())
    with torch.no_grad():
        for n, p in model.named_parameters():
            if model.parameter_group_of(n, 2, train_ref_attention=True) != "frozen":
                p.add_(0.01 * torch.randn_like(p))  # stands for training both stages, ref_attn included
        ref = _forward(model, spec, batch, _ctx(model, spec, batch))
    path = tmp_path / "g2v.safetensors"
    model.save_g2v(path, include_ref_attention=True)
    loaded = G2VModel.from_checkpoint(tiny_transformer(spec, seed=5), path)
    with torch.no_grad():
        out = _forward(loaded, spec, batch, _ctx(loaded, spec, batch))
    assert torch.equal(out, ref)
    fresh = G2VModel(tiny_transformer(spec, seed=5), G2VConfig.tiny())
    with torch.no_grad():
        assert not torch.equal(_forward(fresh, spec, batch, _ctx(fresh, spec, batch)), ref)


def test_checkpoint_without_copied_ref_attention(spec, batch, tmp_path) -> None:
    model = G2VModel(tiny_transformer(spec, seed=1), G2VConfig.tiny())
    with torch.no_grad():
        for n, p in model.named_parameters():
            if model.parameter_group_of(n, 2) != "frozen":
                p.add_(0.01 * torch.randn_like(p))
        ref = _forward(model, spec, batch, _ctx(model, spec, batch))
    path = tmp_path / "g2v.safetensors"
    model.save_g2v(path)
    sd, cfg, _ = G2VModel.read_checkpoint(path)
    assert (
        not any(".ref_attn." in k for k in sd) and any(".attn1." in k for k in sd) and cfg == G2VConfig.tiny()
    )
    loaded = G2VModel.from_checkpoint(tiny_transformer(spec, seed=1), path)
    with torch.no_grad():
        assert torch.equal(_forward(loaded, spec, batch, _ctx(loaded, spec, batch)), ref)


def test_checkpoint_errors(spec, tmp_path) -> None:
    model = G2VModel(tiny_transformer(spec), G2VConfig.tiny())
    with pytest.raises(MissingWeightsError, match="no G2V checkpoint"):
        G2VModel.read_checkpoint(tmp_path / "nope.safetensors")
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(1)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(MissingWeightsError, match="not a G2V checkpoint"):
        G2VModel.read_checkpoint(tmp_path / "other.safetensors")
    sd = model.g2v_state_dict()
    sd.pop("ref_proj.linear.weight")
    with pytest.raises(MissingWeightsError, match="lacks 1 G2V tensors"):
        model.load_g2v_state_dict(sd)
    sd = model.g2v_state_dict()
    sd["ref_proj.linear.weight"] = torch.zeros(3, 3)
    with pytest.raises(MissingWeightsError, match="has shape"):
        model.load_g2v_state_dict(sd)


def test_gradients_reach_encoders_under_checkpointing(spec, batch) -> None:
    grads = []
    for ckpt in (False, True):
        model = G2VModel(tiny_transformer(spec, seed=2), G2VConfig.tiny())
        with torch.no_grad():
            for blk in model.transformer.transformer_blocks:
                blk.flow_gamma.fill_(0.3)
                blk.ref_gate.fill_(0.3)
                blk.alpha_local.fill_(0.5)
                blk.alpha_conf.fill_(0.5)
        model.set_stage(2)
        model.train()
        if ckpt:
            model.transformer.enable_gradient_checkpointing()
        out = _forward(model, spec, batch, _ctx(model, spec, batch))
        out.pow(2).mean().backward()
        g = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        assert g["flow_encoder.conv_in.weight"].abs().sum() > 0
        assert g["ref_proj.linear.weight"].abs().sum() > 0
        assert g["transformer.transformer_blocks.0.alpha_local"].abs() > 0
        assert g["transformer.transformer_blocks.1.attn1.to_q.weight"].abs().sum() > 0
        grads.append(g)
    assert grads[0].keys() == grads[1].keys()
    for n in grads[0]:
        torch.testing.assert_close(grads[0][n], grads[1][n], rtol=1e-4, atol=1e-6, msg=n)


def test_build_context_errors(spec, batch) -> None:
    model = G2VModel(tiny_transformer(spec), G2VConfig.tiny())
    with pytest.raises(ShapeError, match="expected dino_tokens"):
        model.build_context(batch["cond"], spec.grid_hw, batch["dino"][:1], (4, 6))
    with pytest.raises(ShapeError, match="does not tile"):
        model.build_context(batch["cond"], spec.grid_hw, batch["dino"], (5, 6))
    with pytest.raises(ShapeError, match="coords given without valid"):
        model.build_context(batch["cond"], spec.grid_hw, batch["dino"], (4, 6), batch["coords"])
    with pytest.raises(ShapeError, match="must match"):
        model(batch["noisy"], batch["control"][:, :2], batch["text"], batch["t"], None)
