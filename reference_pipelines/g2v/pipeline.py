"""G2V inference: DDIM (50 steps) with classifier-free guidance (6.0) on 49 frames at 480x720 (appendix A).

The rendered clip is the control video (its full latent replaces CogVideoX-I2V's zero-padded first-frame
latent), the real first and last frames are the references (their pixels also replace the control's endpoint
frames, GSFixer's convention), Q^F is injected at every step. Under guidance only the text changes between the
two halves: the conditions and the control latent are duplicated (GSFixer's choice), so guidance pushes
towards the prompt's quality.

Memory options: ``offload=True`` keeps each component on the CPU except while it runs; ``vae_tiling`` and
``vae_slicing`` use diffusers' tiled/sliced VAE decoding.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from v2g.errors import ConfigError, MissingWeightsError, ShapeError

from ._deps import require
from .conditions import (
    adjacent_flows,
    build_flow_geometry,
    endpoint_correspondences,
    latent_frame_indices,
)
from .config import G2VConfig
from .model import G2VModel
from .ref_attention import DinoReferenceEncoder

__all__ = ["DEFAULT_NEGATIVE_PROMPT", "PROMPT_SUFFIX", "G2VPipeline", "rotary_embedding"]

PROMPT_SUFFIX = (
    ". The video is of high quality, and the view is very clear. High quality, masterpiece, best quality."
)
DEFAULT_NEGATIVE_PROMPT = (
    "The video is not of a high quality, it has a low resolution. Watermark present in each frame. The background is "
    "solid. Strange body and strange trajectory. Distortion."
)


def rotary_embedding(
    transformer_config: Any, latent_frames: int, latent_hw: tuple[int, int], device: Any = None
) -> tuple[Tensor, Tensor] | None:
    """CogVideoX 1.0's 3D RoPE (cos, sin), each (F h w, head_dim), or None when the model has no RoPE."""
    if not transformer_config.use_rotary_positional_embeddings:
        return None
    emb = require("diffusers.models.embeddings")
    crops = require(
        "diffusers.pipelines.cogvideo.pipeline_cogvideox_image2video"
    ).get_resize_crop_region_for_grid
    p = transformer_config.patch_size
    gh, gw = latent_hw[0] // p, latent_hw[1] // p
    region = crops((gh, gw), transformer_config.sample_width // p, transformer_config.sample_height // p)
    cos, sin = emb.get_3d_rotary_pos_embed(
        embed_dim=transformer_config.attention_head_dim,
        crops_coords=region,
        grid_size=(gh, gw),
        temporal_size=latent_frames,
        device=device,
    )
    return cos, sin


@dataclass
class G2VPipeline:
    """All G2V inference components.

    Attributes:
        model: the :class:`G2VModel` (None in a pipeline that only builds training data).
        vae: ``AutoencoderKLCogVideoX``.
        scheduler: ``CogVideoXDDIMScheduler`` (v-prediction).
        dino: the frozen :class:`DinoReferenceEncoder`.
        encode_prompt: ``f(list[str]) -> (B, L, text_dim)`` text states padded to ``max_text_seq_length``, or
            None (then pass ``prompt_embeds``).
        depth: a :class:`MonoDepthProvider` (``provider(images) -> (B, 1, H, W)``, ``.is_disparity``), or
            None: M^D is then 1 where the render covers and G^D comes from the rendered depth.
        teacher: a FlowTeacher for the adjacent-frame flow (``teacher(a, b) -> (B, 2, H, W)`` px).
        device: where the model runs.
        dtype: compute dtype (bf16 on GPU).
        offload: keep components on the CPU except while they run.
    """

    model: G2VModel | None
    vae: nn.Module
    scheduler: Any
    dino: DinoReferenceEncoder
    teacher: Callable[[Tensor, Tensor], Tensor]
    encode_prompt: Callable[[list[str]], Tensor] | None = None
    depth: Any = None
    device: torch.device | str = "cpu"
    dtype: torch.dtype = torch.float32
    offload: bool = False

    @contextmanager
    def _on_device(self, module: nn.Module) -> Iterator[nn.Module]:
        if self.offload:
            module.to(self.device)
        try:
            yield module
        finally:
            if self.offload:
                module.to("cpu")

    def place(self) -> G2VPipeline:
        """Move the components to ``device``/``dtype`` (only the model's trunk when ``offload``)."""
        for m in (self.model, self.vae, self.dino):
            if m is None:
                continue
            m.to(dtype=self.dtype)
            m.to("cpu" if self.offload else self.device)
        return self

    # --------------------------------------------------------------------------------------------- components
    @torch.no_grad()
    def encode_video(self, frames: Tensor) -> Tensor:
        """(B, T, 3, H, W) in [0, 1] -> (B, F, C, H/8, W/8) latents times the VAE scaling factor
        (``.mode()``)."""
        with self._on_device(self.vae) as vae:
            x = (frames.to(self.device, self.dtype) * 2 - 1).permute(0, 2, 1, 3, 4)
            lat = vae.encode(x).latent_dist.mode() * vae.config.scaling_factor
        return lat.permute(0, 2, 1, 3, 4)

    @torch.no_grad()
    def decode_latents(self, latents: Tensor) -> Tensor:
        """(B, F, C, h, w) scaled latents -> (B, T, 3, H, W) frames in [0, 1]."""
        with self._on_device(self.vae) as vae:
            x = latents.permute(0, 2, 1, 3, 4) / vae.config.scaling_factor
            video = vae.decode(x.to(self.device, self.dtype)).sample
        return ((video.float() + 1) / 2).clamp(0, 1).permute(0, 2, 1, 3, 4)

    @torch.no_grad()
    def conditions(
        self, frames: Tensor, depths: Tensor, alphas: Tensor | None, cameras: Any, references: Tensor
    ) -> dict[str, Tensor]:
        """Q^F, DINOv2 tokens and endpoint correspondences for one clip.

        Args:
            frames: (T, 3, H, W) rendered RGB in [0, 1], T = 4 k + 1.
            depths: (T, 1, H, W) rendered z-depth.
            alphas: (T, 1, H, W) or None.
            cameras: T cameras (for the reprojection correspondences), or None (unbiased local branch).
            references: (2, 3, H, W) the real endpoint frames.

        Returns:
            ``cond`` (1, T, 4, H, W), ``dino`` (1, 2, M, C), ``coords`` (1, 2, F, h, w, 2), ``valid`` (1, 2,
            F, h, w) (the last two absent without cameras).
        """
        T = frames.shape[0]
        if self.depth is not None:
            mono = torch.cat([self.depth(frames[i : i + 4]) for i in range(0, T, 4)])
            is_disp = bool(getattr(self.depth, "is_disparity", True))
        else:
            mono, is_disp = depths, False
        flows = adjacent_flows(frames, self.teacher)
        c = self.model.config if self.model is not None else G2VConfig()
        cond = build_flow_geometry(
            depths,
            mono,
            flows,
            alphas,
            mono_is_disparity=is_disp,
            rel_scale=c.depth_rel_scale,
            alpha_min=c.depth_alpha_min,
            flow_norm_px=c.flow_norm_px,
        )
        with self._on_device(self.dino) as dino:
            tokens = dino(references[None].to(self.device, self.dtype))
        out = {"cond": cond[None], "dino": tokens}
        if cameras is not None:
            grid = self.grid_hw(frames.shape[-2:])
            coords, valid = endpoint_correspondences(
                depths, cameras, latent_frame_indices(T), (0, T - 1), grid
            )
            out["coords"], out["valid"] = coords[None], valid[None]
        return out

    def grid_hw(self, image_hw: tuple[int, int]) -> tuple[int, int]:
        """The DiT token grid of an image size (VAE x8, then the transformer's patch; 2 without a model)."""
        s = 8 * (self.model.patch_size if self.model is not None else 2)
        return image_hw[0] // s, image_hw[1] // s

    # --------------------------------------------------------------------------------------------- sampling
    @torch.no_grad()
    def sample(
        self,
        control_latents: Tensor,
        cond: dict[str, Tensor],
        prompt_embeds: Tensor,
        negative_prompt_embeds: Tensor | None = None,
        *,
        num_inference_steps: int = 50,
        guidance_scale: float = 6.0,
        generator: torch.Generator | None = None,
        callback: Callable[[int, Tensor], None] | None = None,
    ) -> Tensor:
        """The DDIM loop; returns (B, F, C, h, w) clean latents.

        Args:
            control_latents: (B, F, C, h, w) rendered-clip latents.
            cond: the :meth:`conditions` dict (batched to B).
            prompt_embeds: (B, L, text_dim).
            negative_prompt_embeds: (B, L, text_dim), required when ``guidance_scale > 1``.
        """
        if num_inference_steps < 1:
            raise ConfigError(
                f"G2VPipeline.sample: num_inference_steps must be >= 1, got {num_inference_steps}."
            )
        cfg = guidance_scale > 1.0
        if cfg and negative_prompt_embeds is None:
            raise ConfigError("G2VPipeline.sample: guidance_scale > 1 needs negative_prompt_embeds.")
        B, Fr, _, h, w = control_latents.shape
        grid = (h // self.model.patch_size, w // self.model.patch_size)
        if cond["cond"].shape[0] != B:
            raise ShapeError(
                f"G2VPipeline.sample: conditions for batch {cond['cond'].shape[0]}, latents for {B}."
            )
        with self._on_device(self.model) as model:
            dev = self.device
            dino = cond.get("dino")
            ref_grid = self.dino.grid_hw
            ctx = model.build_context(
                cond["cond"].to(dev, self.dtype),
                grid,
                None if dino is None else dino.to(dev, self.dtype),
                ref_grid,
                None if "coords" not in cond else cond["coords"].to(dev),
                None if "valid" not in cond else cond["valid"].to(dev),
            )
            if cfg:
                ctx = ctx.repeat(2)
                text = torch.cat([negative_prompt_embeds, prompt_embeds]).to(dev, self.dtype)
                control = torch.cat([control_latents] * 2).to(dev, self.dtype)
            else:
                text, control = prompt_embeds.to(dev, self.dtype), control_latents.to(dev, self.dtype)
            rope = rotary_embedding(model.transformer.config, Fr, (h, w), device=dev)
            self.scheduler.set_timesteps(num_inference_steps, device=dev)
            latents = torch.randn(control_latents.shape, generator=generator, dtype=torch.float32).to(dev)
            latents = latents * self.scheduler.init_noise_sigma
            for i, t in enumerate(self.scheduler.timesteps):
                x = torch.cat([latents] * 2) if cfg else latents
                x = self.scheduler.scale_model_input(x, t)
                tt = t.expand(x.shape[0])
                v = model(x.to(self.dtype), control, text, tt, ctx, rope).float()
                if cfg:
                    v_u, v_c = v.chunk(2)
                    v = v_u + guidance_scale * (v_c - v_u)
                latents = self.scheduler.step(v, t, latents, return_dict=False)[0]
                if callback is not None:
                    callback(i, latents)
        return latents

    @torch.no_grad()
    def __call__(
        self,
        frames: Tensor,
        depths: Tensor,
        references: Tensor,
        *,
        alphas: Tensor | None = None,
        cameras: Any = None,
        prompt: str | None = None,
        prompt_embeds: Tensor | None = None,
        negative_prompt_embeds: Tensor | None = None,
        num_inference_steps: int = 50,
        guidance_scale: float = 6.0,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Restore one clip: (T, 3, H, W) rendered frames -> (T, 3, H, W) in [0, 1].

        Args:
            frames: rendered RGB, T = 4 k + 1 (49), H x W the transformer's sample size x 8 (480x720).
            depths: (T, 1, H, W) rendered depth.
            references: (2, 3, H, W) real frames at 0 and T - 1.
            prompt / prompt_embeds: the text (through ``encode_prompt``) or its states (1, L, text_dim).
        """
        if frames.ndim != 4 or references.shape != (2, *frames.shape[1:]):
            raise ShapeError(
                f"G2VPipeline: expected frames (T, 3, H, W) and references (2, 3, H, W), got {tuple(frames.shape)} "
                f"and {tuple(references.shape)}."
            )
        if prompt_embeds is None:
            if self.encode_prompt is None:
                raise ConfigError(
                    "G2VPipeline: give prompt_embeds, or build the pipeline with a text encoder."
                )
            prompt_embeds = self.encode_prompt([(prompt or "") + PROMPT_SUFFIX])
            if negative_prompt_embeds is None:
                negative_prompt_embeds = self.encode_prompt([DEFAULT_NEGATIVE_PROMPT])
        control = frames.clone()
        control[0], control[-1] = references[0], references[1]
        cond = self.conditions(frames, depths, alphas, cameras, references)
        lat = self.encode_video(control[None])
        out = self.sample(
            lat,
            cond,
            prompt_embeds,
            negative_prompt_embeds,
            num_inference_steps=num_inference_steps,
            guidance_scale=guidance_scale,
            generator=generator,
        )
        video = self.decode_latents(out)[0]
        return video.to(frames.device, frames.dtype)

    # --------------------------------------------------------------------------------------------- loading
    @classmethod
    def from_pretrained(
        cls,
        cogvideox_dir: str | Path,
        g2v_weights: str | Path,
        dino_dir: str | Path,
        *,
        teacher: Callable[[Tensor, Tensor], Tensor],
        depth: Any = None,
        device: str = "cuda",
        dtype: torch.dtype = torch.bfloat16,
        offload: bool = False,
        vae_tiling: bool = True,
        vae_slicing: bool = True,
    ) -> G2VPipeline:
        """Load CogVideoX-5B-I2V (local diffusers folder), a G2V checkpoint and DINOv2 (local folder).

        Raises:
            MissingWeightsError: a folder, sub-folder or file is missing (the message names it).
        """
        root = Path(cogvideox_dir)
        for sub in ("transformer", "vae", "scheduler", "text_encoder", "tokenizer"):
            if not (root / sub).is_dir():
                raise MissingWeightsError(
                    f"G2VPipeline.from_pretrained: {str(root / sub)!r} is missing; expected a local CogVideoX-5B-I2V "
                    "diffusers folder (transformer/, vae/, scheduler/, text_encoder/, tokenizer/); pass --g2v-base PATH."
                )
        if not Path(g2v_weights).is_file():
            raise MissingWeightsError(
                f"G2VPipeline.from_pretrained: no G2V checkpoint at {str(g2v_weights)!r}; pass --g2v-weights PATH."
            )
        dino = DinoReferenceEncoder(path=dino_dir)
        diffusers = require("diffusers")
        transformers = require("transformers")
        kw = {"torch_dtype": dtype, "local_files_only": True}
        transformer = diffusers.CogVideoXTransformer3DModel.from_pretrained(
            str(root), subfolder="transformer", **kw
        )
        model = G2VModel.from_checkpoint(transformer, g2v_weights).eval()
        if model.config.dino_dim != dino.dim:
            raise MissingWeightsError(
                f"G2VPipeline.from_pretrained: the checkpoint expects DINOv2 width {model.config.dino_dim}, the model at "
                f"{str(dino_dir)!r} has {dino.dim}."
            )
        dino.image_hw = model.config.dino_hw
        patch = int(dino.model.config.patch_size)
        dino.grid_hw = (dino.image_hw[0] // patch, dino.image_hw[1] // patch)
        dino.skip_tokens, dino.normalize = model.config.dino_skip_tokens, model.config.dino_normalize
        vae = diffusers.AutoencoderKLCogVideoX.from_pretrained(str(root), subfolder="vae", **kw).eval()
        if vae_tiling:
            vae.enable_tiling()
        if vae_slicing:
            vae.enable_slicing()
        scheduler = diffusers.CogVideoXDDIMScheduler.from_pretrained(str(root), subfolder="scheduler")
        tok = transformers.AutoTokenizer.from_pretrained(
            str(root), subfolder="tokenizer", local_files_only=True
        )
        text_encoder = transformers.T5EncoderModel.from_pretrained(
            str(root), subfolder="text_encoder", **kw
        ).eval()
        max_len = int(transformer.config.max_text_seq_length)
        pipe = cls(model, vae, scheduler, dino, teacher, None, depth, device, dtype, offload)

        @torch.no_grad()
        def encode_prompt(prompts: list[str]) -> Tensor:
            ids = tok(
                prompts,
                padding="max_length",
                max_length=max_len,
                truncation=True,
                add_special_tokens=True,
                return_tensors="pt",
            ).input_ids
            with pipe._on_device(text_encoder) as te:
                return te(ids.to(device))[0].to(dtype)

        pipe.encode_prompt = encode_prompt
        if not offload:
            text_encoder.to(device)
        return pipe.place()
