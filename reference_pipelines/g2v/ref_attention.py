"""Endpoint reference tokens (DINOv2) and the flow-guided reference cross-attention (paper eqs. 5-7, app. A).

For block l with X = Norm_cross(H^SA) (video tokens only):

- global branch: ``A_glob = CA(X, [S^0; S^1])``;
- local branch: ``A_loc(q) = sum_r w^r(q) CA(X_q, S^r; B^r)`` with ``w^0 = 1 - tau_t``, ``w^1 = tau_t`` and
  the flow-derived bias ``B^r(q, k) = -|g_k - c^r(q)|^2 / (2 sigma^2)`` (reference-token cells; 0 where q has
  no valid correspondence, i.e. plain attention over S^r);
- fusion: ``A = [A_glob + alpha_local (A_loc - A_glob)] (1 + alpha_conf (1 - M^D_hat))`` and
  ``H <- H + g_ref A``.

Both branches share one set of projections (q, k, v, per-head LayerNorm q/k norms, out). Because the output
projection is affine and the branch weights sum to one, projecting once after the alpha/w mixing equals
projecting each branch. The gate ``g_ref`` (per channel, zero at init) is this implementation's "conditioning
fusion parameter" that keeps the model equal to the base at initialisation while the shared projections stay
frozen (appendix A).
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from v2g.errors import ShapeError

from ._deps import IMAGENET_MEAN, IMAGENET_STD, load_local_model

__all__ = [
    "DinoReferenceEncoder",
    "RefCrossAttention",
    "RefProjector",
    "flow_attention_bias",
    "reference_weights",
]


class RefProjector(nn.Module):
    """The learnable DINOv2 projector: Linear(dino_dim, D) then LayerNorm(D) (GSFixer's layout)."""

    def __init__(self, dino_dim: int, hidden_size: int) -> None:
        super().__init__()
        self.linear = nn.Linear(dino_dim, hidden_size)
        self.norm = nn.LayerNorm(hidden_size)

    def forward(self, tokens: Tensor) -> Tensor:
        return self.norm(self.linear(tokens))


class DinoReferenceEncoder(nn.Module):
    """Frozen DINOv2 patch tokens of the endpoint references.

    Args:
        model: a transformers ``Dinov2Model`` (tests pass a tiny random one), or None to load ``path``.
        path: local folder of a DINOv2 checkpoint (``facebook/dinov2-large`` snapshot); never downloads.
        image_hw: (H, W) the references are resized to (420x630 -> 30x45 patches for ViT-L/14).
        skip_tokens: leading non-patch tokens to drop (1: CLS; 5 for the register variant).
        normalize: apply ImageNet mean/std.

    Raises:
        MissingWeightsError: ``path`` is not a local folder with a ``config.json``.
    """

    def __init__(
        self,
        model: nn.Module | None = None,
        *,
        path: str | Path | None = None,
        image_hw: tuple[int, int] = (420, 630),
        skip_tokens: int = 1,
        normalize: bool = True,
    ) -> None:
        super().__init__()
        if model is None:
            model = load_local_model(
                path,
                "AutoModel",
                what="DinoReferenceEncoder",
                flag="--g2v-dino",
                example="facebook/dinov2-large",
            )
        self.model = model.eval().requires_grad_(False)
        self.image_hw = (int(image_hw[0]), int(image_hw[1]))
        self.skip_tokens = int(skip_tokens)
        self.normalize = bool(normalize)
        patch = int(getattr(model.config, "patch_size", 14))
        self.grid_hw = (self.image_hw[0] // patch, self.image_hw[1] // patch)
        self.dim = int(model.config.hidden_size)

    @torch.no_grad()
    def forward(self, images: Tensor) -> Tensor:
        """(B, R, 3, H, W) references in [0, 1] -> (B, R, M, dino_dim) patch tokens, M = grid_h * grid_w."""
        if images.ndim != 5 or images.shape[2] != 3:
            raise ShapeError(
                f"DinoReferenceEncoder: expected images of shape (B, R, 3, H, W), got {tuple(images.shape)}."
            )
        B, R = images.shape[:2]
        x = F.interpolate(
            images.flatten(0, 1), size=self.image_hw, mode="bilinear", align_corners=False, antialias=True
        )
        if self.normalize:
            x = (x - x.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)) / x.new_tensor(IMAGENET_STD).view(
                1, 3, 1, 1
            )
        param = next(self.model.parameters())
        tok = self.model(pixel_values=x.to(param.dtype)).last_hidden_state[:, self.skip_tokens :]
        M = self.grid_hw[0] * self.grid_hw[1]
        if tok.shape[1] != M:
            raise ShapeError(
                f"DinoReferenceEncoder: the model returned {tok.shape[1]} patch tokens, expected {M} for "
                f"{self.image_hw} (check skip_tokens={self.skip_tokens}: 5 for DINOv2 with registers)."
            )
        return tok.reshape(B, R, M, -1)


def reference_weights(num_latent_frames: int, tokens_per_frame: int, temporal_compression: int = 4) -> Tensor:
    """(F h w, 2) endpoint weights (1 - tau, tau) per video token, tau = t / (T - 1) of the latent frame's
    video frame."""
    T = temporal_compression * (num_latent_frames - 1) + 1
    t = torch.arange(num_latent_frames, dtype=torch.float32) * temporal_compression
    tau = t / max(T - 1, 1)
    w = torch.stack([1 - tau, tau], -1)
    return w.repeat_interleave(tokens_per_frame, dim=0)


def flow_attention_bias(coords: Tensor, valid: Tensor, ref_grid_hw: tuple[int, int], sigma: float) -> Tensor:
    """The flow-derived attention bias B^r(q, k) = -|g_k - c^r(q)|^2 / (2 sigma^2), 0 for invalid queries.

    Args:
        coords: (B, R, F, h, w, 2) correspondence of each video token in reference r, normalised (x / W, y /
            H).
        valid: (B, R, F, h, w) bool.
        ref_grid_hw: (hr, wr) reference-token grid.
        sigma: width in reference-token cells.

    Returns:
        (B, R, F h w, hr wr) float bias.
    """
    if coords.ndim != 6 or coords.shape[-1] != 2 or valid.shape != coords.shape[:-1]:
        raise ShapeError(
            f"flow_attention_bias: expected coords (B, R, F, h, w, 2) and valid (B, R, F, h, w), got "
            f"{tuple(coords.shape)} and {tuple(valid.shape)}."
        )
    hr, wr = ref_grid_hw
    B, R = coords.shape[:2]
    c = (coords * coords.new_tensor([wr, hr])).reshape(B, R, -1, 1, 2)  # in cells
    ys = torch.arange(hr, dtype=coords.dtype, device=coords.device) + 0.5
    xs = torch.arange(wr, dtype=coords.dtype, device=coords.device) + 0.5
    g = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).reshape(1, 1, 1, hr * wr, 2)
    bias = -((g - c) ** 2).sum(-1) / (2 * sigma * sigma)
    return torch.where(valid.reshape(B, R, -1, 1), bias, torch.zeros_like(bias))


class RefCrossAttention(nn.Module):
    """Cross-attention from video tokens to reference tokens with shared q/k/v/out projections.

    Args:
        dim: hidden size D.
        heads: attention heads.
        head_dim: channels per head.
        base_attn: a diffusers ``Attention`` whose projections and q/k norms to copy (``ref_attn_init =
            "copy_self_attn"``), or None for a default init.
    """

    def __init__(self, dim: int, heads: int, head_dim: int, base_attn: nn.Module | None = None) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        inner = heads * head_dim
        if base_attn is not None:
            self.to_q = copy.deepcopy(base_attn.to_q)
            self.to_k = copy.deepcopy(base_attn.to_k)
            self.to_v = copy.deepcopy(base_attn.to_v)
            self.to_out = copy.deepcopy(base_attn.to_out[0])
            self.norm_q = copy.deepcopy(base_attn.norm_q) if base_attn.norm_q is not None else nn.Identity()
            self.norm_k = copy.deepcopy(base_attn.norm_k) if base_attn.norm_k is not None else nn.Identity()
        else:
            self.to_q, self.to_k, self.to_v = (nn.Linear(dim, inner) for _ in range(3))
            self.to_out = nn.Linear(inner, dim)
            self.norm_q, self.norm_k = nn.LayerNorm(head_dim, eps=1e-6), nn.LayerNorm(head_dim, eps=1e-6)

    def _heads(self, x: Tensor) -> Tensor:
        return x.unflatten(-1, (self.heads, self.head_dim)).transpose(-3, -2)  # (..., heads, N, head_dim)

    def forward(
        self,
        x: Tensor,
        refs: Tensor,
        ref_weights: Tensor,
        alpha_local: Tensor,
        bias: Tensor | None = None,
    ) -> Tensor:
        """Fused global/local retrieval before the depth-consistency modulation.

        Args:
            x: (B, N, D) normalised video tokens.
            refs: (B, R, M, D) projected reference tokens.
            ref_weights: (B, N, R) endpoint weights w^r (rows sum to 1).
            alpha_local: scalar, the local/global mix.
            bias: (B, R, N, M) flow-derived bias, or None (the local branch is then unbiased).

        Returns:
            (B, N, D) ``to_out(A_glob + alpha_local (A_loc - A_glob))``.
        """
        B, R, M, _ = refs.shape
        v = self._heads(self.to_v(refs))
        # One compute dtype for q, k, v and the bias, the projections' output dtype: bf16 both under training's
        # autocast (which would run the q/k LayerNorms in FP32) and in bf16 inference.
        q = self.norm_q(self._heads(self.to_q(x))).to(v.dtype)  # (B, h, N, d)
        k = self.norm_k(self._heads(self.to_k(refs))).to(v.dtype)  # (B, R, h, M, d)
        kg = k.permute(0, 2, 1, 3, 4).reshape(B, self.heads, R * M, self.head_dim)
        vg = v.permute(0, 2, 1, 3, 4).reshape(B, self.heads, R * M, self.head_dim)
        a_glob = F.scaled_dot_product_attention(q, kg, vg)
        a_loc = torch.zeros_like(a_glob)
        for r in range(R):
            mask = None if bias is None else bias[:, r, None].to(v.dtype)
            a_r = F.scaled_dot_product_attention(q, k[:, r], v[:, r], attn_mask=mask)
            a_loc = a_loc + ref_weights[:, None, :, r, None].to(q.dtype) * a_r
        a = a_glob + alpha_local.to(q.dtype) * (a_loc - a_glob)
        return self.to_out(a.transpose(1, 2).flatten(2))
