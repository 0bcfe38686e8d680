"""G2VModel: a CogVideoX-I2V transformer with G2V blocks, the FlowEncoder and the DINOv2 projector.

Inputs follow GSFixer's control scheme (g2v.md section 1.5): the transformer keeps its 32-channel input, the
concatenation along channels of the noisy target latent and the *full* rendered-clip latent (instead of
CogVideoX-I2V's zero-padded first-frame latent).

Parameter groups (appendix A):
    gate     (lr_gate, no decay): gamma_l, alpha_local, alpha_conf, g_ref, the depth-gradient gates beta_l.
    cond     (lr): FlowEncoder (trunk + multi-scale projectors), DINOv2 projector.
    backbone (lr, stage 2 only): every block's self-attention ``attn1.*`` and cross-normalisation
        ``norm_cross.*``.
    frozen: the shared cross-attention projections ``ref_attn.*`` (unless ``train_ref_attention``), everything
        else of the transformer, the VAE, the text encoder, DINOv2.

Checkpoints (safetensors) hold the G2V-only tensors plus, when ``include_self_attention``, the (stage-2-tuned)
self-attention; the copied ``ref_attn`` projections are rebuilt from the base weights when they were never
trained.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from v2g.errors import ConfigError, MissingWeightsError, ShapeError

from ._deps import require
from .blocks import G2VContext, install_g2v
from .conditions import to_token_grid
from .config import G2VConfig
from .flow_encoder import FlowEncoder, level_of_block
from .ref_attention import RefProjector, flow_attention_bias, reference_weights

__all__ = ["G2VModel"]

_GATE_NAMES = ("flow_gamma", "alpha_local", "alpha_conf", "ref_gate", "gd_gate")


class G2VModel(nn.Module):
    """The trainable G2V network around a diffusers CogVideoX transformer.

    Args:
        transformer: a ``CogVideoXTransformer3DModel`` (5B-I2V or a tiny test config); its blocks are swapped
            in place.
        config: the G2V architecture.
    """

    def __init__(self, transformer: nn.Module, config: G2VConfig | None = None) -> None:
        super().__init__()
        self.config = config or G2VConfig()
        tcfg = transformer.config
        self.hidden_size = int(tcfg.num_attention_heads * tcfg.attention_head_dim)
        self.patch_size = int(tcfg.patch_size)
        self.temporal_compression = int(tcfg.temporal_compression_ratio)
        self._base_keys = set(transformer.state_dict().keys())
        install_g2v(
            transformer,
            ref_every=self.config.ref_every,
            copy_attn=self.config.ref_attn_init == "copy_self_attn",
        )
        self.transformer = transformer
        c = self.config
        self.flow_encoder = FlowEncoder(
            self.hidden_size,
            cond_channels=c.cond_channels,
            channels=c.flow_channels,
            res_blocks=c.flow_res_blocks,
            temporal_heads=c.flow_temporal_heads,
            downscale=c.flow_downscale,
            temporal_compression=self.temporal_compression,
        )
        self.ref_proj = RefProjector(c.dino_dim, self.hidden_size)
        self.level_of_block = level_of_block(
            len(transformer.transformer_blocks), self.flow_encoder.num_levels
        )

    # ----------------------------------------------------------------------------------------------
    # conditions
    def build_context(
        self,
        cond: Tensor,
        grid_hw: tuple[int, int],
        dino_tokens: Tensor | None = None,
        ref_grid_hw: tuple[int, int] | None = None,
        coords: Tensor | None = None,
        valid: Tensor | None = None,
    ) -> G2VContext:
        """The per-forward context from the conditions of a batch.

        Args:
            cond: (B, T, 4, H, W) Q^F per video frame (channel 0 = M^D).
            grid_hw: (h, w) DiT token grid (latent H / patch, latent W / patch).
            dino_tokens: (B, 2, M, dino_dim) endpoint DINOv2 tokens, or None (no reference injection).
            ref_grid_hw: (hr, wr) with hr * wr = M.
            coords: (B, 2, F, h, w, 2) endpoint correspondences normalised to [0, 1], or None (unbiased local
                branch).
            valid: (B, 2, F, h, w) bool.
        """
        feats = self.flow_encoder(cond, grid_hw)
        B, T = cond.shape[:2]
        frames = (T - 1) // self.temporal_compression + 1
        ctx = G2VContext(feats, self.level_of_block)
        if dino_tokens is None:
            return ctx
        if dino_tokens.ndim != 4 or dino_tokens.shape[0] != B or dino_tokens.shape[1] != 2:
            raise ShapeError(
                f"G2VModel.build_context: expected dino_tokens (B={B}, 2, M, C), got {tuple(dino_tokens.shape)}."
            )
        if ref_grid_hw is None or ref_grid_hw[0] * ref_grid_hw[1] != dino_tokens.shape[2]:
            raise ShapeError(
                f"G2VModel.build_context: ref_grid_hw {ref_grid_hw} does not tile M = {dino_tokens.shape[2]} tokens."
            )
        ctx.refs = self.ref_proj(dino_tokens.to(self.ref_proj.linear.weight.dtype))
        n_tok = grid_hw[0] * grid_hw[1]
        w = reference_weights(frames, n_tok, self.temporal_compression).to(cond)
        ctx.ref_weights = w.unsqueeze(0).expand(B, -1, -1)
        md = torch.stack(
            [to_token_grid(c[:, :1], grid_hw, self.temporal_compression) for c in cond]
        )  # (B, F, 1, h, w)
        ctx.conf = md.reshape(B, -1, 1)
        if coords is not None:
            if valid is None:
                raise ShapeError("G2VModel.build_context: coords given without valid.")
            # One precision in training and inference: the bias is computed in FP32 from FP32 coordinates
            # whatever the compute dtype, and cast to the query's dtype only at the attention call.
            ctx.ref_bias = flow_attention_bias(coords.float(), valid, ref_grid_hw, self.config.ref_sigma)
        return ctx

    def forward(
        self,
        noisy_latents: Tensor,
        control_latents: Tensor,
        prompt_embeds: Tensor,
        timestep: Tensor,
        ctx: G2VContext | None,
        image_rotary_emb: tuple[Tensor, Tensor] | None = None,
    ) -> Tensor:
        """Predict v for (B, F, C, h', w') latents.

        Args:
            noisy_latents: (B, F, C, h', w') noisy target latents.
            control_latents: (B, F, C, h', w') rendered-clip latents (scaled by the VAE scaling factor).
            prompt_embeds: (B, L, text_dim) text-encoder states, L = ``max_text_seq_length``.
            timestep: (B,) integer timesteps.
            ctx: the G2V context, or None for the plain transformer path.
            image_rotary_emb: CogVideoX's 3D RoPE (cos, sin), each (F h w, head_dim), when the model uses
                RoPE.

        Returns:
            (B, F, C, h', w') the v-prediction.
        """
        if noisy_latents.shape != control_latents.shape:
            raise ShapeError(
                f"G2VModel: noisy_latents {tuple(noisy_latents.shape)} and control_latents "
                f"{tuple(control_latents.shape)} must match."
            )
        x = torch.cat([noisy_latents, control_latents], dim=2)
        kwargs = {"g2v": ctx} if ctx is not None else None
        return self.transformer(
            hidden_states=x,
            encoder_hidden_states=prompt_embeds,
            timestep=timestep,
            image_rotary_emb=image_rotary_emb,
            attention_kwargs=kwargs,
            return_dict=False,
        )[0]

    # ----------------------------------------------------------------------------------------------
    # parameters
    def _is_new(self, name: str) -> bool:
        return not name.startswith("transformer.") or name[len("transformer.") :] not in self._base_keys

    def parameter_group_of(self, name: str, stage: int, train_ref_attention: bool = False) -> str:
        """``"gate"``, ``"cond"``, ``"backbone"`` or ``"frozen"`` for a parameter name at a stage (1 or 2)."""
        leaf = name.rsplit(".", 1)[-1]
        if self._is_new(name):
            if leaf in _GATE_NAMES:
                return "gate"
            if ".ref_attn." in name:
                return "cond" if train_ref_attention else "frozen"
            if ".norm_cross." in name:
                return "backbone" if stage >= 2 else "frozen"
            return "cond"
        if stage >= 2 and ".attn1." in name:
            return "backbone"
        return "frozen"

    def set_stage(
        self,
        stage: int,
        *,
        lr: float = 2e-5,
        lr_gate: float = 1e-4,
        weight_decay: float = 1e-2,
        train_ref_attention: bool = False,
    ) -> list[dict[str, Any]]:
        """Set ``requires_grad`` for a training stage and return AdamW parameter groups.

        Args:
            stage: 1 (conditioning modules only) or 2 (also self-attention and cross-normalisation).

        Returns:
            Groups ``{"params", "lr", "weight_decay", "name"}`` for ``torch.optim.AdamW``; empty groups are
            dropped.

        Raises:
            ConfigError: ``stage`` is not 1 or 2.
        """
        if stage not in (1, 2):
            raise ConfigError(f"G2VModel.set_stage: stage must be 1 or 2, got {stage}.")
        groups: dict[str, list[nn.Parameter]] = {"gate": [], "cond": [], "backbone": []}
        for name, p in self.named_parameters():
            g = self.parameter_group_of(name, stage, train_ref_attention)
            p.requires_grad_(g != "frozen")
            if g != "frozen":
                groups[g].append(p)
        spec = {"gate": (lr_gate, 0.0), "cond": (lr, weight_decay), "backbone": (lr, weight_decay)}
        return [
            {"params": ps, "lr": spec[k][0], "weight_decay": spec[k][1], "name": k}
            for k, ps in groups.items()
            if ps
        ]

    # ----------------------------------------------------------------------------------------------
    # checkpoints
    def g2v_state_dict(
        self, *, include_self_attention: bool = True, include_ref_attention: bool | None = None
    ) -> dict[str, Tensor]:
        """The tensors a G2V checkpoint holds (see the module docstring).

        Args:
            include_self_attention: also the blocks' ``attn1.*`` (tuned in stage 2).
            include_ref_attention: also the shared ``ref_attn.*`` projections; default: only when they were
                not copied from the self-attention (``ref_attn_init="random"``). Pass True after training
                them.
        """
        if include_ref_attention is None:
            include_ref_attention = self.config.ref_attn_init != "copy_self_attn"
        copied = not include_ref_attention
        out = {}
        for k, v in self.state_dict().items():
            if self._is_new(k):
                if copied and ".ref_attn." in k:
                    continue
                out[k] = v
            elif include_self_attention and ".attn1." in k:
                out[k] = v
        return out

    def load_g2v_state_dict(self, sd: dict[str, Tensor]) -> None:
        """Load a G2V checkpoint; every missing key must be a base key or a rebuildable ``ref_attn`` copy.

        Raises:
            MissingWeightsError: the checkpoint lacks G2V tensors the model needs, or has unknown keys.
        """
        expected = self.g2v_state_dict(include_self_attention=False).keys()
        missing = sorted(k for k in expected if k not in sd)
        own = self.state_dict()
        unknown = sorted(k for k in sd if k not in own)
        if missing or unknown:
            raise MissingWeightsError(
                f"G2VModel.load_g2v_state_dict: the checkpoint lacks {len(missing)} G2V tensors "
                f"(first: {missing[:3]}) and has {len(unknown)} unknown ones (first: {unknown[:3]}); was it saved "
                "with the same G2VConfig and base transformer?"
            )
        for k, v in sd.items():
            if own[k].shape != v.shape:
                raise MissingWeightsError(
                    f"G2VModel.load_g2v_state_dict: {k} has shape {tuple(v.shape)} in the checkpoint, "
                    f"{tuple(own[k].shape)} in the model."
                )
        self.load_state_dict(sd, strict=False)

    def save_g2v(
        self,
        path: str | Path,
        *,
        include_self_attention: bool = True,
        include_ref_attention: bool | None = None,
        metadata: dict[str, str] | None = None,
    ) -> None:
        """Write the G2V checkpoint as safetensors, with the G2VConfig as JSON metadata."""
        st = require("safetensors.torch", what="G2V checkpoints")
        sd = self.g2v_state_dict(
            include_self_attention=include_self_attention, include_ref_attention=include_ref_attention
        )
        sd = {k: v.detach().contiguous().cpu() for k, v in sd.items()}
        meta = {"g2v_config": self.config.to_json(), "format": "g2v-1"}
        meta.update(metadata or {})
        st.save_file(sd, str(path), metadata=meta)

    @staticmethod
    def read_checkpoint(path: str | Path) -> tuple[dict[str, Tensor], G2VConfig, dict[str, str]]:
        """Read a G2V safetensors checkpoint: (state dict, its G2VConfig, metadata).

        Raises:
            MissingWeightsError: the file does not exist or is not a G2V checkpoint.
        """
        p = Path(path)
        if not p.is_file():
            raise MissingWeightsError(
                f"G2VModel.read_checkpoint: no G2V checkpoint at {str(p)!r}; pass --g2v-weights PATH."
            )
        st = require("safetensors", what="G2V checkpoints")
        with st.safe_open(str(p), framework="pt") as f:
            meta = f.metadata() or {}
            sd = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open is not a dict
        if "g2v_config" not in meta:
            raise MissingWeightsError(
                f"G2VModel.read_checkpoint: {str(p)!r} has no 'g2v_config' metadata; it is not a G2V checkpoint."
            )
        return sd, G2VConfig.from_json(meta["g2v_config"]), dict(meta)

    @classmethod
    def from_checkpoint(cls, transformer: nn.Module, path: str | Path) -> G2VModel:
        """Build the model around ``transformer`` (fresh base weights) and load a G2V checkpoint."""
        sd, cfg, _ = cls.read_checkpoint(path)
        model = cls(transformer, cfg).to(next(transformer.parameters()).dtype)
        model.load_g2v_state_dict(sd)
        return model
