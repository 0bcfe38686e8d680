"""Two-stage G2V fine-tuning on accelerate (appendix A).

Stage 1 (2,000 optimiser steps): FlowEncoder, DINOv2 projector, multi-scale flow projectors, depth-gradient
gates and fusion parameters; VAE and transformer frozen. Stage 2 (8,000 steps): also every block's
self-attention and cross-normalisation. v-prediction MSE, AdamW (lr 2e-5; 1e-4 for scaling/gating parameters,
no decay), 10 warm-up steps then constant (the warm-up restarts with stage 2's fresh optimiser), BF16 autocast
with FP32 trainable weights (frozen weights kept in BF16), effective batch 8 by accumulation, gradient
checkpointing, accelerate checkpoints + resume.

Launch (the engine is accelerate's; configs ship in ``v2g/reference_pipelines/g2v/configs/``)::

    accelerate launch --config_file .../configs/accelerate_ddp.yaml -m v2g.reference_pipelines.g2v.train \
        --data DATA --base CogVideoX-5b-I2V --output-dir runs/g2v
    accelerate launch --cpu --num_processes 1 -m v2g.reference_pipelines.g2v.train --tiny \
        --output-dir /tmp/g2v-tiny

With DeepSpeed ZeRO-2 (``configs/accelerate_deepspeed_zero2.yaml``) run the stages as separate launches
(``--stage 1``, then ``--stage 2 --init-g2v runs/g2v/g2v-stage1.safetensors``): the stage switch rebuilds the
optimiser, which DeepSpeed engines do not support in-process.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError, MissingWeightsError

from ._deps import require
from .config import G2VConfig, G2VTrainConfig
from .data import G2VClipDataset, collate_clips, write_clip, write_index
from .model import G2VModel
from .pipeline import rotary_embedding

__all__ = ["diffusion_loss", "main", "make_tiny_dataset", "train"]


def diffusion_loss(
    model: G2VModel,
    scheduler: Any,
    batch: dict[str, torch.Tensor],
    ref_grid: tuple[int, int],
    *,
    text_dropout: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """The v-prediction loss ``|v_theta(z_t, t, C) - v_t|^2`` of one batch (appendix A, eq. 8)."""
    x0 = batch["target_latents"]
    B, Fr, _, h, w = x0.shape
    dev = x0.device
    n_train = int(scheduler.config.num_train_timesteps)
    t = torch.randint(0, n_train, (B,), generator=generator).to(dev)
    noise = torch.randn(x0.shape, generator=generator).to(dev, x0.dtype)
    zt = scheduler.add_noise(x0, noise, t)
    v = scheduler.get_velocity(x0, noise, t)
    text = batch["prompt_embeds"]
    if text_dropout > 0:
        keep = (torch.rand(B, generator=generator) >= text_dropout).to(dev, text.dtype).view(B, 1, 1)
        text = text * keep
    core = model.module if hasattr(model, "module") else model
    grid = (h // core.patch_size, w // core.patch_size)
    ctx = core.build_context(batch["cond"], grid, batch["dino"], ref_grid, batch["coords"], batch["valid"])
    rope = rotary_embedding(core.transformer.config, Fr, (h, w), device=dev)
    pred = model(zt, batch["control_latents"], text, t, ctx, rope)
    return torch.nn.functional.mse_loss(pred.float(), v.float())


def _cast_for_training(model: G2VModel, frozen_dtype: torch.dtype) -> None:
    """Trainable parameters in FP32 (AdamW master weights); frozen ones in ``frozen_dtype`` to save memory."""
    for p in model.parameters():
        p.data = p.data.float() if p.requires_grad else p.data.to(frozen_dtype)


def make_tiny_dataset(root: str | Path, n_clips: int = 4, seed: int = 0) -> Path:
    """A synthetic dataset of the tiny sizes (random tensors of the right shapes; no models involved)."""
    from .tiny import TinySpec

    s = TinySpec()
    g = torch.Generator().manual_seed(seed)
    F_, (h, w), C = s.latent_frames, s.latent_hw, s.latent_channels
    gh, gw = s.grid_hw
    entries = []
    for i in range(n_clips):
        target = torch.randn(F_, C, h, w, generator=g)
        t = {
            "target_latents": target,
            "control_latents": target + 0.5 * torch.randn(F_, C, h, w, generator=g),
            "cond": torch.rand(s.frames, 4, s.height, s.width, generator=g),
            "dino": torch.randn(2, 24, G2VConfig.tiny().dino_dim, generator=g),
            "coords": torch.rand(2, F_, gh, gw, 2, generator=g),
            "valid": torch.rand(2, F_, gh, gw, generator=g) > 0.2,
            "prompt_embeds": torch.randn(s.text_len, s.text_dim, generator=g),
        }
        entries.append(write_clip(root, f"tiny{i:03d}", t, {"caption": "", "scene": "tiny", "n_views": 3}))
    return write_index(root, entries, ref_grid=(4, 6), frames=s.frames, size=(s.height, s.width))


def _build(args: argparse.Namespace) -> tuple[G2VModel, Any]:
    diffusers = require("diffusers", what="G2V training")
    if args.tiny:
        from .tiny import tiny_scheduler, tiny_transformer

        transformer, scheduler, cfg = tiny_transformer(seed=args.seed), tiny_scheduler(), G2VConfig.tiny()
    else:
        root = Path(args.base or "")
        if not (root / "transformer").is_dir() or not (root / "scheduler").is_dir():
            raise MissingWeightsError(
                f"train: {str(root)!r} is not a local CogVideoX-5B-I2V diffusers folder (needs transformer/ and "
                "scheduler/); pass --base PATH."
            )
        transformer = diffusers.CogVideoXTransformer3DModel.from_pretrained(
            str(root), subfolder="transformer", local_files_only=True
        )
        scheduler = diffusers.CogVideoXDDIMScheduler.from_pretrained(
            str(root), subfolder="scheduler", local_files_only=True
        )
        cfg = G2VConfig()
    if args.init_g2v:
        model = G2VModel.from_checkpoint(transformer, args.init_g2v)
    else:
        model = G2VModel(transformer, cfg)
    return model, scheduler


class _SchedulerSlot:
    """Checkpoints the current stage's LR scheduler (registered once; the scheduler changes with the
    stage)."""

    sched: Any = None

    def state_dict(self) -> dict[str, Any]:
        return self.sched.state_dict() if self.sched is not None else {}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        if self.sched is not None and sd:
            self.sched.load_state_dict(sd)


def _state_file(ckpt: Path) -> Path:
    return ckpt / "g2v_trainer.json"


def _latest_checkpoint(out: Path) -> Path | None:
    cks = sorted((out / "checkpoints").glob("step-*"), key=lambda p: int(p.name.split("-")[1]))
    cks = [c for c in cks if _state_file(c).is_file()]
    return cks[-1] if cks else None


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Run the requested stage(s); returns a summary (steps run, final losses, checkpoint paths)."""
    accelerate = require("accelerate", what="G2V training")
    tc = G2VTrainConfig(
        stage1_steps=args.stage1_steps,
        stage2_steps=args.stage2_steps,
        effective_batch=args.effective_batch,
        batch_per_device=args.batch_per_device,
        mixed_precision=args.mixed_precision,
        gradient_checkpointing=not args.no_gradient_checkpointing,
        checkpoint_every=args.checkpoint_every,
        seed=args.seed,
        train_ref_attention=args.train_ref_attention,
        text_dropout=args.text_dropout,
    )
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    if args.tiny and not args.data:
        args.data = str(make_tiny_dataset(Path(tempfile.mkdtemp(prefix="g2v-tiny-data-"))).parent)
    if not args.data:
        raise ConfigError("train: pass --data DIR (a G2V dataset, see build_dataset) or --tiny.")
    dataset = G2VClipDataset(args.data)
    acc_steps = tc.accumulation_steps(accelerate.PartialState(cpu=args.tiny).num_processes)
    accelerator = accelerate.Accelerator(
        gradient_accumulation_steps=acc_steps,
        mixed_precision=tc.mixed_precision,
        cpu=args.tiny,
        project_dir=str(out),
    )
    accelerate.utils.set_seed(tc.seed)
    model, scheduler = _build(args)
    gen = torch.Generator().manual_seed(tc.seed + accelerator.process_index)
    resume = None
    if args.resume:
        resume = _latest_checkpoint(out) if args.resume == "latest" else Path(args.resume)
        if resume is None or not _state_file(resume).is_file():
            raise MissingWeightsError(
                f"train: no resumable checkpoint at {args.resume!r} (looked in {out / 'checkpoints'})."
            )
    ck_info = json.loads(_state_file(resume).read_text()) if resume else {"step": 0, "stage": 0}
    step = int(ck_info["step"])
    stages = {"1": [1], "2": [2], "both": [1, 2]}[args.stage]
    first = {1: 0, 2: tc.stage1_steps}
    last = {1: tc.stage1_steps, 2: tc.total_steps}
    if args.stage == "2" and step < tc.stage1_steps:
        step = tc.stage1_steps
    losses: list[float] = []
    frozen_dtype = torch.bfloat16 if tc.mixed_precision == "bf16" else torch.float32
    summary: dict[str, Any] = {"checkpoints": [], "stages": []}
    prepared = False
    holder = _SchedulerSlot()
    accelerator.register_for_checkpointing(holder)
    for stage in stages:
        if step >= last[stage]:
            continue
        core = accelerator.unwrap_model(model) if prepared else model
        accelerator.free_memory()  # drop the previous stage's prepared objects before re-preparing
        prepared = True
        groups = core.set_stage(
            stage,
            lr=tc.lr,
            lr_gate=tc.lr_gate,
            weight_decay=tc.weight_decay,
            train_ref_attention=tc.train_ref_attention,
        )
        _cast_for_training(core, frozen_dtype)
        if tc.gradient_checkpointing:
            core.transformer.enable_gradient_checkpointing()
        core.train()
        opt = torch.optim.AdamW(groups, betas=tc.betas)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: tc.lr_factor(s))
        loader = torch.utils.data.DataLoader(
            dataset,
            batch_size=tc.batch_per_device,
            shuffle=True,
            collate_fn=collate_clips,
            drop_last=True,
            generator=torch.Generator().manual_seed(tc.seed + stage),
        )
        if resume is not None and int(ck_info["stage"]) < stage:
            # the previous stage's final state: take its weights, start this stage's optimiser afresh
            st = require("safetensors.torch")
            core.load_state_dict(st.load_file(str(resume / "model.safetensors")))
            _cast_for_training(core, frozen_dtype)
            resume = None
        # The LR schedule counts optimiser steps itself (accelerate would step a prepared scheduler once per
        # process).
        model, opt, loader = accelerator.prepare(core, opt, loader)
        holder.sched = sched
        if resume is not None and first[stage] <= step < last[stage]:
            accelerator.load_state(str(resume))
            resume = None
        summary["stages"].append({"stage": stage, "groups": {g["name"]: len(g["params"]) for g in groups}})
        while step < last[stage]:
            for batch in loader:
                with accelerator.accumulate(model):
                    with accelerator.autocast():
                        loss = diffusion_loss(
                            model,
                            scheduler,
                            batch,
                            dataset.ref_grid,
                            text_dropout=tc.text_dropout,
                            generator=gen,
                        )
                    accelerator.backward(loss)
                    if accelerator.sync_gradients and tc.max_grad_norm > 0:
                        accelerator.clip_grad_norm_(
                            [p for g in groups for p in g["params"]], tc.max_grad_norm
                        )
                    opt.step()
                    opt.zero_grad()
                if accelerator.sync_gradients:
                    sched.step()
                    step += 1
                    losses.append(float(loss.detach()))
                    if accelerator.is_main_process and (step % args.log_every == 0 or step == last[stage]):
                        print(
                            f"stage {stage} step {step}/{tc.total_steps} loss {losses[-1]:.5f} lr {sched.get_last_lr()}",
                            flush=True,
                        )
                    if step % tc.checkpoint_every == 0 or step == last[stage]:
                        ck = out / "checkpoints" / f"step-{step:06d}"
                        accelerator.save_state(str(ck))
                        if accelerator.is_main_process:
                            _state_file(ck).write_text(json.dumps({"step": step, "stage": stage}))
                        summary["checkpoints"].append(str(ck))
                    if step >= last[stage]:
                        break
        accelerator.wait_for_everyone()
        if accelerator.is_main_process:
            name = "g2v-stage1.safetensors" if stage == 1 else "g2v.safetensors"
            accelerator.unwrap_model(model).save_g2v(
                out / name,
                include_self_attention=stage >= 2,
                include_ref_attention=tc.train_ref_attention or None,
                metadata={"stage": str(stage), "step": str(step)},
            )
            summary[f"stage{stage}_weights"] = str(out / name)
    summary.update(step=step, losses=losses)
    return summary


def _parser() -> argparse.ArgumentParser:
    d = G2VTrainConfig()
    p = argparse.ArgumentParser(description="Two-stage G2V fine-tuning (run under `accelerate launch`).")
    p.add_argument("--data", default=None, help="G2V dataset folder (index.json)")
    p.add_argument("--base", default=None, help="local CogVideoX-5B-I2V diffusers folder")
    p.add_argument("--output-dir", required=True)
    p.add_argument("--stage", choices=["1", "2", "both"], default="both")
    p.add_argument("--init-g2v", default=None, help="start from a G2V checkpoint (e.g. stage 1's)")
    p.add_argument("--resume", default=None, help="'latest' or a checkpoint folder")
    p.add_argument("--tiny", action="store_true", help="tiny random models and data on CPU (a smoke run)")
    p.add_argument("--stage1-steps", type=int, default=d.stage1_steps)
    p.add_argument("--stage2-steps", type=int, default=d.stage2_steps)
    p.add_argument("--effective-batch", type=int, default=d.effective_batch)
    p.add_argument("--batch-per-device", type=int, default=d.batch_per_device)
    p.add_argument("--mixed-precision", default=d.mixed_precision, choices=["no", "bf16", "fp16"])
    p.add_argument("--no-gradient-checkpointing", action="store_true")
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--train-ref-attention", action="store_true")
    p.add_argument("--text-dropout", type=float, default=d.text_dropout)
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--seed", type=int, default=d.seed)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    if args.tiny:  # small defaults unless given explicitly
        tiny = {
            "stage1_steps": 2,
            "stage2_steps": 2,
            "effective_batch": 2,
            "checkpoint_every": 2,
            "mixed_precision": "no",
            "log_every": 1,
        }
        for k, v in tiny.items():
            if f"--{k.replace('_', '-')}" not in argv:
                setattr(args, k, v)
    random.seed(args.seed)
    summary = train(args)
    print(
        json.dumps(
            {k: v for k, v in summary.items() if k != "losses"}
            | {"final_loss": summary["losses"][-1] if summary["losses"] else None}
        )
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
