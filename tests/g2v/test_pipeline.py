"""A short DDIM + CFG sampling loop through the tiny G2V pipeline gives finite frames of the right shape."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.g2v.mono_depth import TransformersDepthProvider
from v2g.reference_pipelines.g2v.pipeline import PROMPT_SUFFIX, G2VPipeline
from v2g.reference_pipelines.g2v.tiny import shift_teacher

from v2g.errors import ConfigError, MissingWeightsError, ShapeError


def tiny_pipeline(spec, *, with_depth: bool = True) -> G2VPipeline:
    from v2g.reference_pipelines.g2v.tiny import tiny_pipeline as make

    return make(spec, with_depth=with_depth)


def _clip(spec):
    g = torch.Generator().manual_seed(1)
    T, H, W = spec.frames, spec.height, spec.width
    frames = torch.rand(T, 3, H, W, generator=g)
    depths = 1 + torch.rand(T, 1, H, W, generator=g)
    K = torch.tensor([[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]]).expand(T, 3, 3).clone()
    w2c = torch.eye(4).expand(T, 4, 4).clone()
    w2c[:, 0, 3] = -torch.linspace(0, 0.2, T)
    refs = torch.rand(2, 3, H, W, generator=g)
    return frames, depths, (K, w2c), refs


def test_sampling_loop_gives_finite_frames(spec) -> None:
    pipe = tiny_pipeline(spec)
    frames, depths, cams, refs = _clip(spec)
    steps = []
    out = pipe(
        frames,
        depths,
        refs,
        cameras=cams,
        prompt="a room",
        num_inference_steps=2,
        guidance_scale=6.0,
        generator=torch.Generator().manual_seed(0),
    )
    assert out.shape == frames.shape and out.dtype == frames.dtype
    assert torch.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
    cond = pipe.conditions(frames, depths, None, cams, refs)
    assert cond["cond"].shape == (1, spec.frames, 4, spec.height, spec.width)
    assert cond["dino"].shape == (1, 2, 24, 16) and cond["coords"].shape == (1, 2, 3, 4, 4, 2)
    lat = pipe.encode_video(frames[None])
    assert lat.shape == (1, spec.latent_frames, spec.latent_channels, *spec.latent_hw)
    # guidance changes the result; the same seed reproduces it
    txt = pipe.encode_prompt(["x" + PROMPT_SUFFIX])
    neg = -txt
    a = pipe.sample(
        lat,
        cond,
        txt,
        neg,
        num_inference_steps=1,
        generator=torch.Generator().manual_seed(0),
        callback=lambda i, x: steps.append(i),
    )
    b = pipe.sample(lat, cond, txt, neg, num_inference_steps=1, generator=torch.Generator().manual_seed(0))
    c = pipe.sample(
        lat,
        cond,
        txt,
        None,
        num_inference_steps=1,
        guidance_scale=1.0,
        generator=torch.Generator().manual_seed(0),
    )
    assert steps == [0] and torch.equal(a, b) and not torch.allclose(a, c)


def test_pipeline_without_depth_model_or_cameras(spec) -> None:
    pipe = tiny_pipeline(spec, with_depth=False)
    frames, depths, _, refs = _clip(spec)
    cond = pipe.conditions(frames, depths, None, None, refs)
    assert "coords" not in cond and torch.all(cond["cond"][:, :, 0] == 1)


def test_pipeline_errors(spec, tmp_path) -> None:
    pipe = tiny_pipeline(spec, with_depth=False)
    frames, depths, cams, refs = _clip(spec)
    with pytest.raises(ShapeError, match="references \\(2, 3, H, W\\)"):
        pipe(frames, depths, refs[:1])
    lat = pipe.encode_video(frames[None])
    cond = pipe.conditions(frames, depths, None, cams, refs)
    txt = torch.zeros(1, spec.text_len, spec.text_dim)
    with pytest.raises(ConfigError, match="needs negative_prompt_embeds"):
        pipe.sample(lat, cond, txt, None, num_inference_steps=1)
    with pytest.raises(ConfigError, match="num_inference_steps must be >= 1"):
        pipe.sample(lat, cond, txt, txt, num_inference_steps=0)
    with pytest.raises(ShapeError, match="conditions for batch"):
        pipe.sample(torch.cat([lat, lat]), cond, txt, txt, num_inference_steps=1)
    pipe.encode_prompt = None
    with pytest.raises(ConfigError, match="give prompt_embeds"):
        pipe(frames, depths, refs)
    with pytest.raises(MissingWeightsError, match="transformer"):
        G2VPipeline.from_pretrained(tmp_path, tmp_path / "g2v.safetensors", tmp_path, teacher=shift_teacher)
    for sub in ("transformer", "vae", "scheduler", "text_encoder", "tokenizer"):
        (tmp_path / sub).mkdir()
    with pytest.raises(MissingWeightsError, match="no G2V checkpoint"):
        G2VPipeline.from_pretrained(tmp_path, tmp_path / "g2v.safetensors", tmp_path, teacher=shift_teacher)
    (tmp_path / "g2v.safetensors").write_bytes(b"")
    with pytest.raises(MissingWeightsError, match="DinoReferenceEncoder: no model"):
        G2VPipeline.from_pretrained(
            tmp_path, tmp_path / "g2v.safetensors", tmp_path / "dino", teacher=shift_teacher
        )
    with pytest.raises(MissingWeightsError, match="TransformersDepthProvider: no model"):
        TransformersDepthProvider(path=tmp_path / "depth")
