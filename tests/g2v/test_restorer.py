"""G2VRestorer against the pipeline's Restorer protocol, with the tiny pipeline; configuration and errors."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest
import torch
from v2g.reference_pipelines.g2v.restorer import G2VRestorer, G2VRestorerConfig, add_cli_args, default_teacher
from v2g.reference_pipelines.g2v.tiny import tiny_pipeline
from v2g.reference_pipelines.restorers.protocol import ClipToRestore, Restorer

from v2g.errors import ConfigError, MissingWeightsError


def _clip(T: int = 6, H: int = 40, W: int = 56) -> ClipToRestore:
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]]).expand(T, 3, 3).clone()
    w2c = torch.eye(4).expand(T, 4, 4).clone()
    w2c[:, 0, 3] = -torch.linspace(0, 0.1, T)
    return ClipToRestore(
        frames=torch.rand(T, 3, H, W, generator=g),
        depths=1 + torch.rand(T, 1, H, W, generator=g),
        alphas=torch.ones(T, 1, H, W),
        cameras=(K, w2c),
        references={0: torch.rand(3, H, W, generator=g)},
        clip_id="r0c1",
    )


def test_restore_any_size_through_the_protocol(spec) -> None:
    captions = []
    import v2g

    pipe = tiny_pipeline(spec, teacher=default_teacher())
    assert isinstance(pipe.teacher, v2g.DISTeacher)
    r = G2VRestorer(
        G2VRestorerConfig(steps=2, device="cpu", dtype="fp32"),
        pipeline=pipe,
        captioner=lambda im: captions.append(im.shape) or "a chair",
    )
    assert isinstance(r, Restorer) and r.name == "g2v"
    clip = _clip()
    out = r.restore(clip)
    assert out.shape == clip.frames.shape and torch.isfinite(out).all() and 0 <= out.min() and out.max() <= 1
    assert r.last_info["model_size"] == (9, 64, 64) and r.last_info["references_used"] == [True, False]
    assert captions == [torch.Size([3, 64, 64])] and r.last_info["prompt"] == "a chair"


def test_restorer_from_local_folders(tiny_folders) -> None:
    """The whole loading path (CogVideoX folder, G2V checkpoint, DINOv2) through the CLI-style config."""
    p = add_cli_args(argparse.ArgumentParser())
    d = tiny_folders
    ns = p.parse_args(
        [
            "--g2v-weights",
            str(d / "g2v.safetensors"),
            "--g2v-base",
            str(d / "base"),
            "--g2v-dino",
            str(d / "dino"),
            "--g2v-steps",
            "1",
            "--g2v-dtype",
            "fp32",
            "--g2v-prompt",
            "a room",
        ]
    )
    ns.device = "cpu"
    r = G2VRestorer.from_cli_args(ns)
    clip = _clip(T=5, H=32, W=48)
    out = r.restore(clip)
    assert out.shape == clip.frames.shape and torch.isfinite(out).all()
    blk = r.pipeline.model.transformer.transformer_blocks[0]
    assert torch.all(blk.flow_gamma == 0.1)  # the checkpoint was loaded
    assert r.last_info["prompt"] == "a room"


def test_config_from_cli_args_and_errors(tmp_path) -> None:
    p = add_cli_args(argparse.ArgumentParser())
    ns = p.parse_args(
        [
            "--g2v-weights",
            "w.safetensors",
            "--g2v-base",
            "base",
            "--g2v-dino",
            "dino",
            "--g2v-steps",
            "20",
            "--g2v-prompt",
            "a room",
            "--g2v-offload",
        ]
    )
    ns.device = "cpu"
    c = G2VRestorerConfig.from_cli_args(ns)
    assert (c.weights, c.base, c.dino, c.steps, c.prompt, c.offload, c.device, c.guidance) == (
        "w.safetensors",
        "base",
        "dino",
        20,
        "a room",
        True,
        "cpu",
        6.0,
    )
    with pytest.raises(MissingWeightsError, match=r"--g2v-weights .*--g2v-base .*--g2v-dino"):
        G2VRestorer.from_cli_args(ns)
    with pytest.raises(MissingWeightsError, match="--g2v-depth-model"):
        G2VRestorerConfig(depth_model=str(tmp_path)).check_paths()
    with pytest.raises(ConfigError, match="dtype must be one of"):
        G2VRestorerConfig(dtype="int8")
    with pytest.raises(ConfigError, match="steps >= 1"):
        G2VRestorerConfig(steps=0)


def test_registry_factory(tiny_folders) -> None:
    from v2g.reference_pipelines.g2v.restorer import make_g2v_restorer, register_g2v_restorer
    from v2g.reference_pipelines.restorers.registry import available_restorers, make_restorer

    register_g2v_restorer()
    assert "g2v" in available_restorers()
    d = tiny_folders
    r = make_restorer(
        "g2v",
        weights=str(d / "g2v.safetensors"),
        base=str(d / "base"),
        dino=str(d / "dino"),
        device="cpu",
        dtype="fp32",
        steps=1,
    )
    assert isinstance(r, G2VRestorer) and r.config.steps == 1
    with pytest.raises(ConfigError, match="unknown options"):
        make_g2v_restorer(weigths="x")


def test_import_is_lazy() -> None:
    code = (
        "import sys, v2g, v2g.reference_pipelines, v2g.reference_pipelines.g2v, v2g.reference_pipelines.g2v.restorer;"
        "bad = [m for m in ('diffusers', 'transformers', 'accelerate') if m in sys.modules]; print(bad); assert not bad"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr


def test_missing_dependency_message(monkeypatch) -> None:
    from v2g.reference_pipelines.g2v import _deps

    from v2g.errors import MissingDependencyError

    monkeypatch.setitem(sys.modules, "diffusers_missing_for_test", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'v2g\[g2v\]'"):
        _deps.require("diffusers_missing_for_test")
