"""Tiny random-weight stand-ins of every G2V component, for CPU tests and the ``--tiny`` training run.

Shapes: 9 video frames at 64x64 -> 3 latent frames of 4 channels at 8x8 -> a 4x4 token grid (48 video
tokens), text length 8 and width 32; DINOv2 width 16 on 56x84 references (4x6 = 24 tokens). Nothing here is a
trained model.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ._deps import require
from .config import G2VConfig

__all__ = [
    "TinySpec",
    "shift_teacher",
    "tiny_depth_model",
    "tiny_dino",
    "tiny_pipeline",
    "tiny_scheduler",
    "tiny_transformer",
    "tiny_vae",
]


@dataclass(frozen=True)
class TinySpec:
    """The tiny sizes (video frames, pixels, latent channels, text length and width)."""

    frames: int = 9
    height: int = 64
    width: int = 64
    latent_channels: int = 4
    text_len: int = 8
    text_dim: int = 32

    @property
    def latent_frames(self) -> int:
        return (self.frames - 1) // 4 + 1

    @property
    def latent_hw(self) -> tuple[int, int]:
        return self.height // 8, self.width // 8

    @property
    def grid_hw(self) -> tuple[int, int]:
        return self.height // 16, self.width // 16


def tiny_transformer(spec: TinySpec = TinySpec(), seed: int = 0, num_layers: int = 2) -> nn.Module:
    """A random ``CogVideoXTransformer3DModel`` with the 5B-I2V layout (learned positions + RoPE, 2x channels
    in)."""
    diffusers = require("diffusers")
    torch.manual_seed(seed)
    h, w = spec.latent_hw
    return diffusers.CogVideoXTransformer3DModel(
        num_attention_heads=2,
        attention_head_dim=16,
        in_channels=2 * spec.latent_channels,
        out_channels=spec.latent_channels,
        time_embed_dim=32,
        text_embed_dim=spec.text_dim,
        num_layers=num_layers,
        sample_width=w,
        sample_height=h,
        sample_frames=spec.frames,
        max_text_seq_length=spec.text_len,
        use_rotary_positional_embeddings=True,
        use_learned_positional_embeddings=True,
    )


def tiny_vae(spec: TinySpec = TinySpec(), seed: int = 0) -> nn.Module:
    """A random ``AutoencoderKLCogVideoX`` (x8 spatial, x4 temporal, ``spec.latent_channels`` latents)."""
    diffusers = require("diffusers")
    torch.manual_seed(seed)
    return diffusers.AutoencoderKLCogVideoX(
        block_out_channels=(8, 8, 8, 8),
        latent_channels=spec.latent_channels,
        layers_per_block=1,
        norm_num_groups=2,
        temporal_compression_ratio=4,
        scaling_factor=0.7,
    )


def tiny_scheduler() -> object:
    """CogVideoX's DDIM scheduler with the 5B-I2V settings (v-prediction, zero-SNR, trailing spacing)."""
    diffusers = require("diffusers")
    return diffusers.CogVideoXDDIMScheduler(
        prediction_type="v_prediction",
        timestep_spacing="trailing",
        rescale_betas_zero_snr=True,
        clip_sample=False,
        snr_shift_scale=1.0,
        beta_schedule="scaled_linear",
        beta_start=0.00085,
        beta_end=0.012,
    )


def tiny_dino(config: G2VConfig | None = None, seed: int = 0) -> nn.Module:
    """A random transformers ``Dinov2Model`` of width ``config.dino_dim``."""
    transformers = require("transformers")
    cfg = config or G2VConfig.tiny()
    torch.manual_seed(seed)
    return transformers.Dinov2Model(
        transformers.Dinov2Config(
            hidden_size=cfg.dino_dim,
            num_hidden_layers=2,
            num_attention_heads=2,
            mlp_ratio=2,
            patch_size=14,
            image_size=56,
        )
    ).eval()


def tiny_depth_model(seed: int = 0) -> nn.Module:
    """A random transformers ``DepthAnythingForDepthEstimation`` with a two-layer DINOv2 backbone."""
    transformers = require("transformers")
    torch.manual_seed(seed)
    backbone = transformers.Dinov2Config(
        hidden_size=16,
        num_hidden_layers=4,
        num_attention_heads=2,
        mlp_ratio=2,
        patch_size=14,
        image_size=56,
        out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,
    )
    cfg = transformers.DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=16,
        neck_hidden_sizes=[8, 8, 8, 8],
        fusion_hidden_size=8,
        head_hidden_size=8,
        patch_size=14,
    )
    return transformers.DepthAnythingForDepthEstimation(cfg).eval()


def shift_teacher(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """A stand-in FlowTeacher for tests: a constant one-pixel flow to the right."""
    f = torch.zeros(a.shape[0], 2, *a.shape[-2:], dtype=a.dtype, device=a.device)
    f[:, 0] = 1.0
    return f


def tiny_pipeline(
    spec: TinySpec = TinySpec(), *, with_depth: bool = True, open_gates: float = 0.2, teacher=None
):
    """A complete random-weight :class:`G2VPipeline` of the tiny sizes (the prompt encoder maps a prompt to
    fixed random states; prompts with the quality suffix get the opposite sign of the negative prompt's)."""
    from .model import G2VModel
    from .mono_depth import TransformersDepthProvider
    from .pipeline import PROMPT_SUFFIX, G2VPipeline
    from .ref_attention import DinoReferenceEncoder

    cfg = G2VConfig.tiny()
    model = G2VModel(tiny_transformer(spec), cfg).eval()
    with torch.no_grad():  # open the gates so the conditions take part
        for blk in model.transformer.transformer_blocks:
            for name in ("flow_gamma", "ref_gate", "alpha_local", "alpha_conf"):
                getattr(blk, name).fill_(open_gates)
    dino = DinoReferenceEncoder(tiny_dino(cfg), image_hw=cfg.dino_hw)
    depth = TransformersDepthProvider(tiny_depth_model(), input_size=56) if with_depth else None
    txt = torch.randn(1, spec.text_len, spec.text_dim, generator=torch.Generator().manual_seed(0))

    def encode_prompt(prompts: list[str]) -> torch.Tensor:
        sign = 1.0 if prompts[0].endswith(PROMPT_SUFFIX) else -1.0
        return txt.expand(len(prompts), -1, -1) * sign

    return G2VPipeline(
        model, tiny_vae(spec), tiny_scheduler(), dino, teacher or shift_teacher, encode_prompt, depth
    )
