"""Configuration of the G2V restorer: the architecture (:class:`G2VConfig`) and the training recipe
(:class:`G2VTrainConfig`).

The defaults are the paper's (section 3.2, section 4.1 "Implementation Details", appendix A); where the paper
is silent the choice is named in the field's comment and in ``docs/g2v.md``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from v2g.errors import ConfigError

__all__ = ["COGVIDEOX_5B_I2V_TRANSFORMER", "G2VConfig", "G2VTrainConfig"]

# diffusers' ``CogVideoXTransformer3DModel`` configuration of CogVideoX-5B-I2V (its ``transformer/config.json``),
# for building the real architecture without weights (on the meta device) and for size estimates.
COGVIDEOX_5B_I2V_TRANSFORMER: dict[str, Any] = {
    "activation_fn": "gelu-approximate",
    "attention_bias": True,
    "attention_head_dim": 64,
    "dropout": 0.0,
    "flip_sin_to_cos": True,
    "freq_shift": 0,
    "in_channels": 32,
    "max_text_seq_length": 226,
    "norm_elementwise_affine": True,
    "norm_eps": 1e-05,
    "num_attention_heads": 48,
    "num_layers": 42,
    "out_channels": 16,
    "patch_size": 2,
    "sample_frames": 49,
    "sample_height": 60,
    "sample_width": 90,
    "spatial_interpolation_scale": 1.875,
    "temporal_compression_ratio": 4,
    "temporal_interpolation_scale": 1.0,
    "text_embed_dim": 4096,
    "time_embed_dim": 512,
    "timestep_activation_fn": "silu",
    "use_learned_positional_embeddings": True,
    "use_rotary_positional_embeddings": True,
}


@dataclass
class G2VConfig:
    """The G2V architecture on top of a CogVideoX-I2V transformer.

    Attributes:
        cond_channels: channels of the Flow-Geometry condition Q^F = [M^D, G^D, F_x, F_y] (4).
        flow_downscale: PixelUnshuffle factor of the FlowEncoder input (FloVD: 8, the VAE's spatial factor).
        flow_channels: channels of each FlowEncoder level; the number of levels is S, the paper's multi-scale
            count.
        flow_res_blocks: residual blocks per level (FloVD-FVSM: 2).
        flow_temporal_heads: heads of the temporal self-attention after each residual block (over latent
            frames).
        dino_dim: DINOv2 token width (ViT-L/14: 1024).
        dino_hw: (H, W) the endpoint references are resized to before DINOv2; 420x630 gives a 30x45 patch
            grid, one DINO patch per DiT token at 480x720.
        dino_skip_tokens: leading non-patch tokens to drop (1 = CLS for ``Dinov2Model``; 5 with registers).
        dino_normalize: apply ImageNet mean/std before DINOv2 (must match between training and inference).
        ref_every: reference cross-attention in every ``ref_every``-th block (1 = every block, the paper's
            setting).
        ref_sigma: width of the flow-derived attention bias, in reference-token cells.
        ref_attn_init: ``"copy_self_attn"``: the shared cross-attention projections start as a copy of the
            block's self-attention projections (they stay frozen, appendix A); ``"random"``: default init
            (then train them, ``G2VTrainConfig.train_ref_attention=True``).
        depth_rel_scale: lambda of M^D = exp(-|D_mono_aligned - D_render| / (lambda D_render)).
        depth_alpha_min: rendered opacity below which a pixel counts as empty (M^D = 0 there).
        flow_norm_px: (s_x, s_y) of the flow normalisation sign(f) sqrt(|f| / s) at 720x480 (scaled with
            size).
    """

    cond_channels: int = 4
    flow_downscale: int = 8
    flow_channels: tuple[int, ...] = (320, 640, 1280, 1280)
    flow_res_blocks: int = 2
    flow_temporal_heads: int = 8
    dino_dim: int = 1024
    dino_hw: tuple[int, int] = (420, 630)
    dino_skip_tokens: int = 1
    dino_normalize: bool = True
    ref_every: int = 1
    ref_sigma: float = 1.5
    ref_attn_init: str = "copy_self_attn"
    depth_rel_scale: float = 0.1
    depth_alpha_min: float = 0.5
    flow_norm_px: tuple[float, float] = (60.0, 36.0)

    def __post_init__(self) -> None:
        self.flow_channels = tuple(int(c) for c in self.flow_channels)
        self.dino_hw = (int(self.dino_hw[0]), int(self.dino_hw[1]))
        self.flow_norm_px = (float(self.flow_norm_px[0]), float(self.flow_norm_px[1]))
        if self.cond_channels < 1:
            raise ConfigError(f"G2VConfig: cond_channels must be >= 1, got {self.cond_channels}.")
        if len(self.flow_channels) < 1 or min(self.flow_channels) < 1:
            raise ConfigError(
                f"G2VConfig: flow_channels must be a non-empty tuple of positive ints, got {self.flow_channels}."
            )
        for c in self.flow_channels:
            if c % self.flow_temporal_heads:
                raise ConfigError(
                    f"G2VConfig: every flow_channels entry must be divisible by flow_temporal_heads="
                    f"{self.flow_temporal_heads}, got {self.flow_channels}."
                )
        if self.ref_every < 1:
            raise ConfigError(f"G2VConfig: ref_every must be >= 1, got {self.ref_every}.")
        if self.ref_attn_init not in ("copy_self_attn", "random"):
            raise ConfigError(
                f"G2VConfig: ref_attn_init must be 'copy_self_attn' or 'random', got {self.ref_attn_init!r}."
            )
        if self.ref_sigma <= 0 or self.depth_rel_scale <= 0:
            raise ConfigError(
                f"G2VConfig: ref_sigma and depth_rel_scale must be > 0, got {self.ref_sigma} and {self.depth_rel_scale}."
            )

    @classmethod
    def cogvideox_5b_i2v(cls) -> G2VConfig:
        """The paper's configuration for CogVideoX-5B-I2V with DINOv2 ViT-L/14 (the defaults)."""
        return cls()

    @classmethod
    def tiny(cls) -> G2VConfig:
        """A few-thousand-parameter configuration for CPU tests (pair with a tiny transformer and DINOv2)."""
        return cls(
            flow_channels=(8, 16), flow_res_blocks=1, flow_temporal_heads=2, dino_dim=16, dino_hw=(56, 84)
        )

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> G2VConfig:
        data = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(
                f"G2VConfig.from_json: unknown fields {sorted(unknown)}; known: {sorted(known)}."
            )
        return cls(**data)


@dataclass
class G2VTrainConfig:
    """The two-stage fine-tuning recipe of appendix A.

    Attributes:
        stage1_steps: optimiser steps of stage 1 (conditioning modules only; VAE and transformer frozen):
            2,000.
        stage2_steps: optimiser steps of stage 2 (also self-attention and cross-normalisation): 8,000.
        lr: learning rate of the standard trainable modules (2e-5).
        lr_gate: learning rate of the newly introduced scaling and gating parameters (1e-4).
        warmup_steps: linear warm-up steps, then constant (10).
        effective_batch: clips per optimiser step over all processes and accumulation (8).
        batch_per_device: clips per forward on one process; accumulation = effective / (batch * processes).
        weight_decay: AdamW weight decay of non-gate parameters (not in the paper; 0.01, diffusers' default
            1e-2).
        betas: AdamW betas (not in the paper; the torch defaults).
        max_grad_norm: gradient clipping (not in the paper; 1.0 as in CogVideoX fine-tuning scripts; 0
            disables).
        mixed_precision: ``"bf16"`` (the paper), ``"no"`` for CPU tests.
        gradient_checkpointing: checkpoint every transformer block.
        text_dropout: probability of replacing a clip's prompt states by the empty prompt's (classifier-free
            guidance dropout, so that the guidance scale 6.0 used at inference has an unconditional branch to
            contrast with; the paper gives no value: 0.1, the common choice).
        train_ref_attention: also train the shared cross-attention projections (the paper keeps them frozen).
        checkpoint_every: save an accelerate state (model, optimiser, scheduler, RNG) every this many steps.
        seed: the global seed.
    """

    stage1_steps: int = 2000
    stage2_steps: int = 8000
    lr: float = 2e-5
    lr_gate: float = 1e-4
    warmup_steps: int = 10
    effective_batch: int = 8
    batch_per_device: int = 1
    weight_decay: float = 1e-2
    betas: tuple[float, float] = (0.9, 0.999)
    max_grad_norm: float = 1.0
    mixed_precision: str = "bf16"
    gradient_checkpointing: bool = True
    text_dropout: float = 0.1
    train_ref_attention: bool = False
    checkpoint_every: int = 500
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.stage1_steps < 0 or self.stage2_steps < 0:
            raise ConfigError(
                f"G2VTrainConfig: stage steps must be >= 0, got {self.stage1_steps} and {self.stage2_steps}."
            )
        if self.effective_batch < 1 or self.batch_per_device < 1:
            raise ConfigError(
                f"G2VTrainConfig: effective_batch and batch_per_device must be >= 1, got {self.effective_batch} "
                f"and {self.batch_per_device}."
            )
        if self.mixed_precision not in ("no", "bf16", "fp16"):
            raise ConfigError(
                f"G2VTrainConfig: mixed_precision must be 'no', 'bf16' or 'fp16', got {self.mixed_precision!r}."
            )
        if not 0.0 <= self.text_dropout < 1.0:
            raise ConfigError(f"G2VTrainConfig: text_dropout must be in [0, 1), got {self.text_dropout}.")

    @property
    def total_steps(self) -> int:
        return self.stage1_steps + self.stage2_steps

    def stage_of_step(self, step: int) -> int:
        """1 for optimiser steps [0, stage1_steps), else 2."""
        return 1 if step < self.stage1_steps else 2

    def accumulation_steps(self, num_processes: int) -> int:
        """Gradient-accumulation steps that make ``effective_batch`` from ``batch_per_device`` x
        ``num_processes``.

        Raises:
            ConfigError: ``effective_batch`` is not a multiple of ``batch_per_device * num_processes``.
        """
        per_step = self.batch_per_device * int(num_processes)
        if self.effective_batch % per_step:
            raise ConfigError(
                f"G2VTrainConfig: effective_batch={self.effective_batch} is not a multiple of batch_per_device x "
                f"processes = {self.batch_per_device} x {num_processes}; pick values whose product divides it."
            )
        return self.effective_batch // per_step

    def lr_factor(self, step: int) -> float:
        """The schedule: linear warm-up over ``warmup_steps`` optimiser steps, then 1 (constant)."""
        if self.warmup_steps <= 0:
            return 1.0
        return min(1.0, (step + 1) / self.warmup_steps)
