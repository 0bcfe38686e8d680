"""G2V transformer blocks: a ``CogVideoXBlock`` subclass swapped in place, sharing the base block's modules.

diffusers is not forked: :func:`install_g2v` replaces each ``transformer.transformer_blocks[i]`` by a
:class:`G2VBlock` that *shares* the base block's ``norm1``, ``attn1``, ``norm2`` and ``ff`` (so base
state-dict keys do not change) and adds new keys (``flow_gamma``, ``norm_cross``, ``ref_attn``,
``alpha_local``, ``alpha_conf``, ``ref_gate``). The per-forward conditions travel in
``attention_kwargs["g2v"]`` (a :class:`G2VContext`), which ``CogVideoXTransformer3DModel.forward`` hands to
every block untouched, also under gradient checkpointing.

Block forward (paper eqs. 4-7; CogVideoX's adaptive-norm gates kept):

    n, n_e, g, g_e = Norm1(H, E, temb)
    H_sa = H + g * Attn(n + gamma_l Phi_l, n_e)            # flow before self-attention
    A = [A_glob + alpha_local (A_loc - A_glob)] (1 + alpha_conf (1 - M^D_hat))
    H' = H_sa + g_ref * A                                  # after self-attention, before the feed-forward
    ... Norm2 / FF unchanged

``gamma_l``, ``alpha_local``, ``alpha_conf`` and ``g_ref`` start at zero: the model equals the base at
initialisation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from ._deps import require
from .ref_attention import RefCrossAttention

__all__ = ["G2VContext", "install_g2v", "make_g2v_block_class"]


@dataclass
class G2VContext:
    """Per-forward conditions shared by all blocks (batch B must match the transformer's batch).

    Attributes:
        flow_feats: S tensors (B, N, D), the FlowEncoder levels.
        level_of_block: block index -> level index.
        refs: (B, R, M, D) projected reference tokens, or None (no reference injection).
        ref_weights: (B, N, R) endpoint weights w^r.
        ref_bias: (B, R, N, M) flow-derived attention bias, or None.
        conf: (B, N, 1) M^D resized to the tokens, in [0, 1].
    """

    flow_feats: list[Tensor]
    level_of_block: list[int]
    refs: Tensor | None = None
    ref_weights: Tensor | None = None
    ref_bias: Tensor | None = None
    conf: Tensor | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def repeat(self, n: int) -> G2VContext:
        """The context for an n-times repeated batch (classifier-free guidance duplicates conditions)."""

        def rep(x: Tensor | None) -> Tensor | None:
            return None if x is None else torch.cat([x] * n)

        return G2VContext(
            [rep(f) for f in self.flow_feats],  # type: ignore[misc]
            self.level_of_block,
            rep(self.refs),
            rep(self.ref_weights),
            rep(self.ref_bias),
            rep(self.conf),
            dict(self.extra),
        )


_BLOCK_CLASS: dict[type, type] = {}


def make_g2v_block_class(base_cls: type) -> type:
    """The :class:`G2VBlock` subclass of ``base_cls`` (diffusers' ``CogVideoXBlock``), built once per base
    class."""
    if base_cls in _BLOCK_CLASS:
        return _BLOCK_CLASS[base_cls]

    class G2VBlock(base_cls):  # type: ignore[misc, valid-type]
        """A CogVideoXBlock with flow injection before and reference retrieval after self-attention."""

        g2v_index: int
        has_ref: bool

        @classmethod
        def from_base(cls, base: nn.Module, index: int, *, use_ref: bool, copy_attn: bool) -> nn.Module:
            blk = cls.__new__(cls)
            nn.Module.__init__(blk)
            for name, mod in base.named_children():
                setattr(blk, name, mod)  # shared: base keys unchanged
            attn = base.attn1
            dim = attn.to_q.in_features
            heads = attn.heads
            head_dim = attn.to_q.out_features // heads
            ref_param = attn.to_q.weight
            blk.g2v_index = int(index)
            blk.has_ref = bool(use_ref)
            blk.flow_gamma = nn.Parameter(torch.zeros(dim, dtype=ref_param.dtype, device=ref_param.device))
            if use_ref:
                blk.norm_cross = nn.LayerNorm(dim, eps=1e-6).to(ref_param)
                blk.ref_attn = RefCrossAttention(dim, heads, head_dim, attn if copy_attn else None).to(
                    ref_param
                )
                blk.alpha_local = nn.Parameter(
                    torch.zeros((), dtype=ref_param.dtype, device=ref_param.device)
                )
                blk.alpha_conf = nn.Parameter(torch.zeros((), dtype=ref_param.dtype, device=ref_param.device))
                blk.ref_gate = nn.Parameter(torch.zeros(dim, dtype=ref_param.dtype, device=ref_param.device))
            return blk

        def forward(
            self,
            hidden_states: Tensor,
            encoder_hidden_states: Tensor,
            temb: Tensor,
            image_rotary_emb: tuple[Tensor, Tensor] | None = None,
            attention_kwargs: dict[str, Any] | None = None,
        ) -> tuple[Tensor, Tensor]:
            attention_kwargs = dict(attention_kwargs or {})
            ctx: G2VContext | None = attention_kwargs.pop("g2v", None)
            text_len = encoder_hidden_states.size(1)
            nh, ne, gate_msa, enc_gate_msa = self.norm1(hidden_states, encoder_hidden_states, temb)
            if ctx is not None and ctx.flow_feats:
                phi = ctx.flow_feats[ctx.level_of_block[self.g2v_index]]
                nh = nh + (self.flow_gamma * phi).to(nh.dtype)  # keep the stream's dtype (bf16 base)
            ah, ae = self.attn1(
                hidden_states=nh,
                encoder_hidden_states=ne,
                image_rotary_emb=image_rotary_emb,
                **attention_kwargs,
            )
            hidden_states = hidden_states + gate_msa * ah
            encoder_hidden_states = encoder_hidden_states + enc_gate_msa * ae
            if ctx is not None and self.has_ref and ctx.refs is not None:
                x = self.norm_cross(hidden_states)
                a = self.ref_attn(x, ctx.refs.to(x.dtype), ctx.ref_weights, self.alpha_local, ctx.ref_bias)
                if ctx.conf is not None:
                    a = a * (1 + self.alpha_conf * (1 - ctx.conf.to(a.dtype)))
                hidden_states = hidden_states + (self.ref_gate * a).to(hidden_states.dtype)
            nh, ne, gate_ff, enc_gate_ff = self.norm2(hidden_states, encoder_hidden_states, temb)
            ff = self.ff(torch.cat([ne, nh], dim=1))
            hidden_states = hidden_states + gate_ff * ff[:, text_len:]
            encoder_hidden_states = encoder_hidden_states + enc_gate_ff * ff[:, :text_len]
            return hidden_states, encoder_hidden_states

    G2VBlock.__name__ = G2VBlock.__qualname__ = "G2VBlock"
    _BLOCK_CLASS[base_cls] = G2VBlock
    return G2VBlock


def install_g2v(transformer: nn.Module, *, ref_every: int = 1, copy_attn: bool = True) -> nn.Module:
    """Swap every block of a ``CogVideoXTransformer3DModel`` for a :class:`G2VBlock` in place (idempotent).

    Args:
        transformer: the diffusers transformer.
        ref_every: reference cross-attention in blocks ``i % ref_every == 0``.
        copy_attn: initialise the shared cross-attention projections from the block's self-attention.

    Returns:
        The same transformer.
    """
    diffusers = require("diffusers")
    base_cls = diffusers.models.transformers.cogvideox_transformer_3d.CogVideoXBlock
    cls = make_g2v_block_class(base_cls)
    blocks = transformer.transformer_blocks
    for i, b in enumerate(blocks):
        if isinstance(b, cls):
            continue
        blocks[i] = cls.from_base(b, i, use_ref=(i % ref_every == 0), copy_attn=copy_attn)
    return transformer
