"""Memory and time per G2V block at the real width and token count (bf16 forward + backward; needs a GPU).

Builds a CogVideoX transformer of ``--blocks`` real-width blocks (48 heads x 64 = 3072, time embedding 512,
text 226 x 4096) with random weights, installs G2V, and runs forward + backward at 49 frames x 480x720 (13 x
30 x 45 = 17,550 video tokens + 226 text tokens) with 2 x 1350 DINO reference tokens and the flow bias, in
stage 2 (attention trainable). Prints ms and peak GiB per block, for the base block and the G2V block, with
and without gradient
checkpointing. Run::

    python benchmarks/bench_g2v_blocks.py --blocks 2 [--no-ref] [--checkpointing]

CPU runs are refused unless ``--allow-cpu --frames 5 --small`` (a smoke run at reduced size; figures are
meaningless).
"""

from __future__ import annotations

import argparse
import platform
import time

import torch


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--blocks", type=int, default=2)
    p.add_argument("--frames", type=int, default=49)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-ref", action="store_true")
    p.add_argument("--checkpointing", action="store_true")
    p.add_argument("--allow-cpu", action="store_true")
    p.add_argument("--small", action="store_true", help="tiny width (smoke test only)")
    a = p.parse_args()
    cuda = torch.cuda.is_available()
    if not cuda and not a.allow_cpu:
        raise SystemExit(
            "bench_g2v_blocks: no CUDA device; this benchmark measures GPU memory (use --allow-cpu --small to smoke-test)."
        )
    dev = torch.device("cuda" if cuda else "cpu")
    dtype = torch.bfloat16
    import diffusers
    from v2g.reference_pipelines.g2v.config import G2VConfig
    from v2g.reference_pipelines.g2v.model import G2VModel

    heads, hd, text_dim, temb = (48, 64, 4096, 512) if not a.small else (2, 16, 32, 32)
    H, W = (480, 720) if not a.small else (64, 96)
    lh, lw = H // 8, W // 8
    F_ = (a.frames - 1) // 4 + 1
    cfg = G2VConfig(ref_every=1) if not a.small else G2VConfig.tiny()
    tr = diffusers.CogVideoXTransformer3DModel(
        num_attention_heads=heads,
        attention_head_dim=hd,
        in_channels=32 if not a.small else 8,
        out_channels=16 if not a.small else 4,
        time_embed_dim=temb,
        text_embed_dim=text_dim,
        num_layers=a.blocks,
        sample_width=lw,
        sample_height=lh,
        sample_frames=a.frames,
        max_text_seq_length=226 if not a.small else 8,
        use_rotary_positional_embeddings=True,
        use_learned_positional_embeddings=True,
    )
    C = tr.config.out_channels
    model = G2VModel(tr, cfg)
    model.set_stage(2)
    model.to(dev, dtype)
    if a.checkpointing:
        model.transformer.enable_gradient_checkpointing()
    gh, gw = lh // 2, lw // 2
    M = (cfg.dino_hw[0] // 14) * (cfg.dino_hw[1] // 14)
    B = 1
    x = torch.randn(B, F_, C, lh, lw, device=dev, dtype=dtype)
    txt = torch.randn(B, tr.config.max_text_seq_length, text_dim, device=dev, dtype=dtype)
    cond = torch.rand(B, a.frames, 4, H, W, device=dev, dtype=dtype)
    dino = None if a.no_ref else torch.randn(B, 2, M, cfg.dino_dim, device=dev, dtype=dtype)
    coords = torch.rand(B, 2, F_, gh, gw, 2, device=dev)
    valid = torch.ones(B, 2, F_, gh, gw, dtype=torch.bool, device=dev)
    from v2g.reference_pipelines.g2v.pipeline import rotary_embedding

    rope = rotary_embedding(tr.config, F_, (lh, lw), device=dev)
    t = torch.tensor([500], device=dev)
    print(
        f"device: {torch.cuda.get_device_name() if cuda else platform.processor() or 'cpu'}; torch {torch.__version__}; "
        f"tokens: {F_ * gh * gw} video + {tr.config.max_text_seq_length} text; refs: {0 if a.no_ref else 2 * M}; "
        f"blocks {a.blocks}; checkpointing {a.checkpointing}"
    )

    def step() -> None:
        with torch.autocast(dev.type, dtype=dtype):
            ctx = model.build_context(
                cond,
                (gh, gw),
                dino,
                (cfg.dino_hw[0] // 14, cfg.dino_hw[1] // 14),
                None if a.no_ref else coords,
                None if a.no_ref else valid,
            )
            out = model(x, x, txt, t, ctx, rope)
        out.float().pow(2).mean().backward()
        model.zero_grad(set_to_none=True)

    step()  # warm-up
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    for _ in range(a.repeats):
        step()
    if cuda:
        torch.cuda.synchronize()
    dt = (time.perf_counter() - t0) / a.repeats
    peak = torch.cuda.max_memory_allocated() / 2**30 if cuda else float("nan")
    params = sum(p.numel() for p in model.parameters()) / 1e6
    print(
        f"forward+backward {dt * 1e3:.1f} ms total, {dt * 1e3 / a.blocks:.1f} ms per block (incl. encoders); "
        f"peak {peak:.2f} GiB; {params:.1f} M params"
    )


if __name__ == "__main__":
    main()
