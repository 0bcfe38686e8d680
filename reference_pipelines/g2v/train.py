"""Two-stage G2V fine-tuning on accelerate (appendix A), single- or multi-process, DDP or DeepSpeed ZeRO-2.

Stage 1 (2,000 optimiser steps): FlowEncoder, DINOv2 projector, multi-scale flow projectors, depth-gradient
gates and fusion parameters; VAE and transformer frozen. Stage 2 (8,000 steps): also every block's
self-attention and cross-normalisation. v-prediction MSE, AdamW (lr 2e-5; 1e-4 for scaling/gating parameters,
no decay), 10 warm-up steps then constant (the warm-up restarts with stage 2's fresh optimiser), BF16 autocast
with FP32 trainable weights and the frozen base loaded in BF16, effective batch 8 by accumulation, gradient
checkpointing, text dropout 0.1 for classifier-free guidance (not in the paper; see docs/g2v.md).

Launch (configs ship in the package, ``v2g/reference_pipelines/g2v/configs/``)::

    accelerate launch --config_file .../configs/accelerate_ddp.yaml -m v2g.reference_pipelines.g2v.train \
        --data DATA --base CogVideoX-5b-I2V --output-dir runs/g2v
    torchrun --nproc_per_node 2 -m v2g.reference_pipelines.g2v.train --tiny --output-dir /tmp/g2v-tiny

Under DeepSpeed (``configs/accelerate_deepspeed_zero2.yaml``, or ``--deepspeed``) the stages are separate
launches (``--stage 1``, then ``--stage 2 --init-g2v runs/g2v/g2v-stage1.safetensors``): a DeepSpeed engine
cannot swap its optimiser in-process, so ``--stage both`` is refused there.

Determinism: the data order (:mod:`.stream`) and every random draw (:mod:`.randomness`) are functions of the
seed, the optimiser step and the clip, so a run equals itself across process counts at the same global batch
and across resumes.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError, MissingWeightsError

from ._deps import require
from .checkpointing import (
    base_identity,
    latest_checkpoint,
    load_optimizer,
    load_trainable,
    read_trainer_state,
    rotate,
    save_optimizer,
    save_trainable,
    write_trainer_state,
)
from .config import G2VConfig, G2VTrainConfig
from .data import ShardWriter, collate_clips
from .distributed import config_path, resolve_deepspeed_config, using_deepspeed
from .memory import memory_plan
from .model import G2VModel
from .pipeline import rotary_embedding
from .randomness import sample_diffusion_draws
from .stream import G2VShardStream

__all__ = ["diffusion_loss", "load_base", "main", "make_tiny_dataset", "train"]


def diffusion_loss(
    model: G2VModel,
    scheduler: Any,
    batch: dict[str, torch.Tensor],
    ref_grid: tuple[int, int],
    *,
    seed: int,
    step: int,
    text_dropout: float = 0.0,
    null_prompt: torch.Tensor | None = None,
) -> torch.Tensor:
    """The v-prediction loss ``|v_theta(z_t, t, C) - v_t|^2`` of one micro-batch (appendix A, eq. 8).

    The timestep, noise and dropout coin of each clip come from (seed, step, clip index): see
    :func:`.randomness.sample_diffusion_draws`. A dropped clip's text states become ``null_prompt`` (the empty
    prompt's states, (L, text_dim)), or zeros when None.
    """
    x0 = batch["target_latents"]
    B, Fr, _, h, w = x0.shape
    dev = x0.device
    n_train = int(scheduler.config.num_train_timesteps)
    t, noise, coin = sample_diffusion_draws(seed, step, batch["index"].cpu(), tuple(x0.shape[1:]), n_train)
    t, noise = t.to(dev), noise.to(dev, x0.dtype)
    zt = scheduler.add_noise(x0, noise, t)
    v = scheduler.get_velocity(x0, noise, t)
    text = batch["prompt_embeds"]
    if text_dropout > 0:
        drop = (coin < text_dropout).to(dev).view(B, 1, 1)
        null = torch.zeros_like(text[:1]) if null_prompt is None else null_prompt.to(text)[None]
        text = torch.where(drop, null, text)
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


def make_tiny_dataset(root: str | Path, n_clips: int = 4, seed: int = 0, clips_per_shard: int = 2) -> Path:
    """A synthetic sharded dataset of the tiny sizes (random tensors of the right shapes; no models
    involved)."""
    from .tiny import TinySpec

    s = TinySpec()
    g = torch.Generator().manual_seed(seed)
    F_, (h, w), C = s.latent_frames, s.latent_hw, s.latent_channels
    gh, gw = s.grid_hw
    with ShardWriter(root, clips_per_shard=clips_per_shard) as writer:
        for i in range(n_clips):
            target = torch.randn(F_, C, h, w, generator=g)
            flow = torch.rand(s.frames, 2, s.height, s.width, generator=g) * 2 - 1
            t = {
                "target_latents": target,
                "control_latents": target + 0.5 * torch.randn(F_, C, h, w, generator=g),
                "cond": torch.cat([torch.rand(s.frames, 2, s.height, s.width, generator=g), flow], 1),
                "dino": torch.randn(2, 24, G2VConfig.tiny().dino_dim, generator=g),
                "coords": torch.rand(2, F_, gh, gw, 2, generator=g),
                "valid": torch.rand(2, F_, gh, gw, generator=g) > 0.2,
                "prompt_embeds": torch.randn(s.text_len, s.text_dim, generator=g),
            }
            writer.add(f"tiny{i:03d}", t, {"caption": "", "scene": "tiny", "n_views": 3})
        null = torch.randn(s.text_len, s.text_dim, generator=g)
        return writer.close(ref_grid=(4, 6), frames=s.frames, size=(s.height, s.width), null_prompt=null)


def load_base(path: str | Path, dtype: torch.dtype) -> tuple[Any, Any]:
    """The CogVideoX-I2V transformer (in ``dtype``: bf16 halves host and GPU memory of the frozen base) and
    its scheduler from a local diffusers folder.

    Raises:
        MissingWeightsError: the folder lacks ``transformer/`` or ``scheduler/``.
    """
    diffusers = require("diffusers", what="G2V training")
    root = Path(path or "")
    if not (root / "transformer").is_dir() or not (root / "scheduler").is_dir():
        raise MissingWeightsError(
            f"train: {str(root)!r} is not a local CogVideoX-5B-I2V diffusers folder (needs transformer/ and "
            "scheduler/); pass --base PATH."
        )
    transformer = diffusers.CogVideoXTransformer3DModel.from_pretrained(
        str(root), subfolder="transformer", torch_dtype=dtype, local_files_only=True
    )
    scheduler = diffusers.CogVideoXDDIMScheduler.from_pretrained(
        str(root), subfolder="scheduler", local_files_only=True
    )
    return transformer, scheduler


def _g2v_config(spec: str | None, tiny: bool) -> G2VConfig:
    if spec in (None, ""):
        return G2VConfig.tiny() if tiny else G2VConfig()
    if spec in ("tiny", "full"):
        return G2VConfig.tiny() if spec == "tiny" else G2VConfig()
    p = Path(spec)
    if not p.is_file():
        raise ConfigError(
            f"train: --g2v-config must be 'tiny', 'full' or a G2VConfig JSON file, got {spec!r}."
        )
    return G2VConfig.from_json(p.read_text())


def _build(
    args: argparse.Namespace, dtype: torch.dtype, config: G2VConfig | None = None
) -> tuple[G2VModel, Any, dict[str, Any]]:
    if args.tiny:
        from .tiny import tiny_scheduler, tiny_transformer

        transformer, scheduler = tiny_transformer(seed=args.seed), tiny_scheduler()
        if dtype != torch.float32:
            transformer.to(dtype)
    else:
        transformer, scheduler = load_base(args.base, dtype)
    identity = base_identity(transformer, None if args.tiny else Path(args.base) / "transformer")
    if args.init_g2v:
        model = G2VModel.from_checkpoint(transformer, args.init_g2v)
    else:
        model = G2VModel(transformer, config or _g2v_config(None, args.tiny))
    return model, scheduler, identity


def _train_config(args: argparse.Namespace) -> G2VTrainConfig:
    return G2VTrainConfig(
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
        max_grad_norm=args.max_grad_norm,
    )


def _accelerator(args: argparse.Namespace, tc: G2VTrainConfig, deepspeed: bool) -> tuple[Any, int]:
    accelerate = require("accelerate", what="G2V training")
    if deepspeed and not torch.cuda.is_available():
        raise ConfigError(
            "train: DeepSpeed was requested (--deepspeed or an accelerate DeepSpeed config) but no CUDA GPU is visible; "
            "accelerate ignores DeepSpeed on CPU. Launch on GPUs, or drop --deepspeed for DDP."
        )
    cpu = args.tiny and not deepspeed
    state = accelerate.PartialState(cpu=cpu)
    world = state.num_processes
    acc_steps = tc.accumulation_steps(world)
    plugin = None
    if deepspeed:
        ds_cfg = resolve_deepspeed_config(
            args.deepspeed_config or config_path("deepspeed_zero2.json"),
            micro_batch=tc.batch_per_device,
            accumulation=acc_steps,
            world_size=world,
            max_grad_norm=tc.max_grad_norm,
            mixed_precision=tc.mixed_precision,
        )
        plugin = accelerate.utils.DeepSpeedPlugin(
            hf_ds_config=ds_cfg, gradient_accumulation_steps=acc_steps, gradient_clipping=tc.max_grad_norm
        )
    accelerator = accelerate.Accelerator(
        gradient_accumulation_steps=acc_steps,
        mixed_precision=tc.mixed_precision,
        cpu=cpu,
        deepspeed_plugin=plugin,
    )
    return accelerator, acc_steps


def _resume_dir(args: argparse.Namespace, out: Path) -> Path | None:
    if not args.resume:
        return None
    ck = latest_checkpoint(out) if args.resume == "latest" else Path(args.resume)
    if ck is None:
        raise MissingWeightsError(
            f"train: no resumable checkpoint at {args.resume!r} (looked in {out / 'checkpoints'})."
        )
    return ck


def _check_resume(
    ck_state: dict[str, Any], identity: dict[str, Any], tc: G2VTrainConfig, streams: int
) -> None:
    """Refuse a resume that could not continue the same run."""
    for key, now in (("seed", tc.seed), ("global_batch", tc.effective_batch), ("data_streams", streams)):
        if ck_state.get(key) != now:
            raise ConfigError(
                f"train: the checkpoint has {key}={ck_state.get(key)}, this launch {now}; resume with the same value "
                "(the data order and the random draws depend on it)."
            )
    base = ck_state.get("base", {})
    if base.get("sha256") != identity["sha256"]:
        raise ConfigError(
            f"train: the checkpoint was trained on a base with SHA-256 {base.get('sha256')} ({base.get('path')}), "
            f"but the base loaded now has {identity['sha256']} ({identity['path']}); pass the same --base."
        )


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Run the requested stage(s); returns a summary (steps, losses, gradient norms, checkpoints, layout)."""
    tc = _train_config(args)
    g2v_config = _g2v_config(args.g2v_config, args.tiny)
    ds = using_deepspeed(args.deepspeed)
    if ds and args.stage == "both":
        raise ConfigError(
            "train: --stage both switches optimisers inside one process, which a DeepSpeed engine cannot do; run "
            "--stage 1, then --stage 2 --init-g2v OUT/g2v-stage1.safetensors (or --resume latest) as two launches."
        )
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    if args.tiny and not args.data:
        args.data = str(make_tiny_dataset(Path(tempfile.mkdtemp(prefix="g2v-tiny-data-"))).parent)
    if not args.data:
        raise ConfigError("train: pass --data DIR (a G2V dataset, see build_dataset) or --tiny.")
    accelerator, acc_steps = _accelerator(args, tc, ds)
    world, rank = accelerator.num_processes, accelerator.process_index
    frozen_dtype = torch.bfloat16 if tc.mixed_precision == "bf16" else torch.float32
    model, scheduler, identity = _build(args, frozen_dtype, g2v_config)
    stream = G2VShardStream(
        args.data,
        streams=args.data_streams,
        seed=tc.seed,
        world_size=world,
        rank=rank,
        batch_size=tc.batch_per_device,
        accumulation=acc_steps,
        num_workers=args.num_workers,
    )
    ref_grid, null_prompt = stream.manifest.ref_grid, stream.manifest.null_prompt
    resume = _resume_dir(args, out)
    ck_state = (
        read_trainer_state(resume) if resume else {"step": 0, "stage": 0, "epoch": 0, "step_in_epoch": 0}
    )
    if resume:
        _check_resume(ck_state, identity, tc, args.data_streams)
    step, epoch, step_in_epoch = int(ck_state["step"]), int(ck_state["epoch"]), int(ck_state["step_in_epoch"])
    stages = {"1": [1], "2": [2], "both": [1, 2]}[args.stage]
    first = {1: 0, 2: tc.stage1_steps}
    last = {1: tc.stage1_steps, 2: tc.total_steps}
    if args.stage == "2" and step < tc.stage1_steps:
        step = tc.stage1_steps
    clip_log = (out / "logs" / f"rank-{rank}.jsonl") if args.log_clips else None
    if clip_log is not None:
        clip_log.parent.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "checkpoints": [],
        "stages": [],
        "num_processes": world,
        "distributed_type": str(accelerator.distributed_type),
        "accumulation": acc_steps,
        "deepspeed": ds,
        "base": identity,
        "rank": rank,
    }
    losses: list[float] = []
    grad_norms: list[float] = []
    prepared = False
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
        for g in groups:
            g["base_lr"] = g["lr"]
        opt = torch.optim.AdamW(groups, betas=tc.betas)
        names = {id(p): n for n, p in core.named_parameters()}
        mid_stage = (
            resume is not None and int(ck_state["stage"]) == stage and first[stage] <= step < last[stage]
        )
        if resume is not None:
            load_trainable(
                core, resume / "trainable.safetensors"
            )  # a previous stage's end, or this stage's state
            if mid_stage and not ds:
                load_optimizer(opt, names, resume / "optimizer.safetensors")
        model, opt = accelerator.prepare(core, opt)
        if mid_stage and ds:
            accelerator.load_state(str(resume / "deepspeed"), load_module_strict=False)
        resume = None
        plan = memory_plan(
            core,
            stage,
            train_ref_attention=tc.train_ref_attention,
            frozen_dtype=frozen_dtype,
            world_size=world,
            zero_stage=2 if ds else 0,
        )
        summary["stages"].append(
            {
                "stage": stage,
                "groups": {g["name"]: len(g["params"]) for g in groups},
                "memory_plan": plan.as_dict(),
            }
        )
        trainable = [p for g in groups for p in g["params"]]
        while step < last[stage]:
            stream.set_epoch(epoch, start_batch=step_in_epoch * acc_steps)
            loader = torch.utils.data.DataLoader(
                stream,
                batch_size=tc.batch_per_device,
                num_workers=args.num_workers,
                collate_fn=collate_clips,
                pin_memory=accelerator.device.type == "cuda",
            )
            step_loss = torch.zeros((), device=accelerator.device)
            for batch in loader:
                if clip_log is not None:
                    with clip_log.open("a") as f:
                        f.write(json.dumps({"step": step, "clips": batch["index"].tolist()}) + "\n")
                batch = {k: v.to(accelerator.device) for k, v in batch.items()}
                with accelerator.accumulate(model):
                    with accelerator.autocast():
                        loss = diffusion_loss(
                            model,
                            scheduler,
                            batch,
                            ref_grid,
                            seed=tc.seed,
                            step=step,
                            text_dropout=tc.text_dropout,
                            null_prompt=null_prompt,
                        )
                    # the rate is set before backward: under DeepSpeed the engine steps inside backward
                    factor = tc.lr_factor(step - first[stage])
                    for g in opt.param_groups:
                        g["lr"] = g["base_lr"] * factor
                    accelerator.backward(loss)
                    step_loss += loss.detach() / acc_steps
                    if accelerator.sync_gradients:
                        max_norm = tc.max_grad_norm if tc.max_grad_norm > 0 else float("inf")
                        norm = accelerator.clip_grad_norm_(trainable, max_norm)
                        grad_norms.append(float(norm) if norm is not None else float("nan"))
                    opt.step()
                    opt.zero_grad()
                if not accelerator.sync_gradients:
                    continue
                losses.append(float(accelerator.reduce(step_loss, reduction="mean")))  # ranks x micro-batches
                step_loss = torch.zeros((), device=accelerator.device)
                step += 1
                step_in_epoch += 1
                if accelerator.is_main_process and (step % args.log_every == 0 or step == last[stage]):
                    print(
                        f"stage {stage} step {step}/{tc.total_steps} loss {losses[-1]:.5f} lr {factor * tc.lr:.3g}",
                        flush=True,
                    )
                if step % tc.checkpoint_every == 0 or step == last[stage]:
                    ck = _save_checkpoint(
                        accelerator,
                        model,
                        opt,
                        names,
                        out,
                        step,
                        stage,
                        epoch,
                        step_in_epoch,
                        tc,
                        args,
                        identity,
                        ds,
                    )
                    summary["checkpoints"].append(str(ck))
                if step >= last[stage]:
                    break
            else:
                epoch, step_in_epoch = epoch + 1, 0
        accelerator.wait_for_everyone()
        if accelerator.is_main_process:
            name = "g2v-stage1.safetensors" if stage == 1 else "g2v.safetensors"
            accelerator.unwrap_model(model).save_g2v(
                out / name,
                include_self_attention=stage >= 2,
                include_ref_attention=tc.train_ref_attention or None,
                metadata={"stage": str(stage), "step": str(step), "base_sha256": identity["sha256"]},
            )
            summary[f"stage{stage}_weights"] = str(out / name)
    summary.update(
        step=step,
        epoch=epoch,
        step_in_epoch=step_in_epoch,
        losses=losses,
        grad_norms=grad_norms,
        gradient_checkpointing=tc.gradient_checkpointing,
    )
    return summary


def _save_checkpoint(
    accelerator: Any,
    model: Any,
    opt: Any,
    names: dict[int, str],
    out: Path,
    step: int,
    stage: int,
    epoch: int,
    step_in_epoch: int,
    tc: G2VTrainConfig,
    args: argparse.Namespace,
    identity: dict[str, Any],
    ds: bool,
) -> Path:
    """Write one checkpoint (trainable weights, optimiser state, trainer state) and rotate old ones."""
    ck = out / "checkpoints" / f"step-{step:06d}"
    core = accelerator.unwrap_model(model)
    if accelerator.is_main_process:
        ck.mkdir(parents=True, exist_ok=True)
        meta = {
            "stage": str(stage),
            "step": str(step),
            "g2v_config": core.config.to_json(),
            "base_path": str(identity["path"]),
            "base_sha256": identity["sha256"],
        }
        save_trainable(core, ck / "trainable.safetensors", meta)
        if not ds:  # under DDP every rank holds the same optimiser state
            save_optimizer(getattr(opt, "optimizer", opt), names, ck / "optimizer.safetensors")
    if ds:  # ZeRO partitions live on every rank: the engine writes them (frozen parameters excluded)
        accelerator.save_state(str(ck / "deepspeed"), exclude_frozen_parameters=True)
    accelerator.wait_for_everyone()
    if accelerator.is_main_process:
        write_trainer_state(
            ck,
            {
                "step": step,
                "stage": stage,
                "epoch": epoch,
                "step_in_epoch": step_in_epoch,
                "seed": tc.seed,
                "global_batch": tc.effective_batch,
                "data_streams": args.data_streams,
                "world_size": accelerator.num_processes,
                "base": identity,
            },
        )
        rotate(out, args.keep_last)
    accelerator.wait_for_everyone()
    return ck


def _parser() -> argparse.ArgumentParser:
    d = G2VTrainConfig()
    p = argparse.ArgumentParser(
        description="Two-stage G2V fine-tuning (run under `accelerate launch` or torchrun)."
    )
    p.add_argument("--data", default=None, help="G2V dataset folder (index.json + shards/)")
    p.add_argument("--base", default=None, help="local CogVideoX-5B-I2V diffusers folder")
    p.add_argument("--output-dir", required=True)
    p.add_argument("--stage", choices=["1", "2", "both"], default="both")
    p.add_argument("--init-g2v", default=None, help="start from a G2V checkpoint (e.g. stage 1's)")
    p.add_argument("--g2v-config", default=None, help="'full' (default), 'tiny' or a G2VConfig JSON file")
    p.add_argument("--resume", default=None, help="'latest' or a checkpoint folder")
    p.add_argument("--keep-last", type=int, default=3, help="checkpoints to keep (0 keeps all)")
    p.add_argument("--tiny", action="store_true", help="tiny random models and data on CPU (a smoke run)")
    p.add_argument(
        "--deepspeed",
        action="store_true",
        help="DeepSpeed ZeRO-2 (implied by an accelerate DeepSpeed config)",
    )
    p.add_argument(
        "--deepspeed-config", default=None, help="DeepSpeed JSON (default: the packaged deepspeed_zero2.json)"
    )
    p.add_argument("--stage1-steps", type=int, default=d.stage1_steps)
    p.add_argument("--stage2-steps", type=int, default=d.stage2_steps)
    p.add_argument("--effective-batch", type=int, default=d.effective_batch)
    p.add_argument("--batch-per-device", type=int, default=d.batch_per_device)
    p.add_argument("--mixed-precision", default=d.mixed_precision, choices=["no", "bf16", "fp16"])
    p.add_argument("--no-gradient-checkpointing", action="store_true")
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--train-ref-attention", action="store_true")
    p.add_argument("--text-dropout", type=float, default=d.text_dropout)
    p.add_argument("--max-grad-norm", type=float, default=d.max_grad_norm)
    p.add_argument("--num-workers", type=int, default=4, help="data-loader worker processes per rank")
    p.add_argument("--data-streams", type=int, default=8, help="streams of the epoch order (see stream.py)")
    p.add_argument(
        "--log-clips", action="store_true", help="write each rank's clip indices per step to logs/"
    )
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
            "num_workers": 0,
            "data_streams": 2,
        }
        for k, v in tiny.items():
            if f"--{k.replace('_', '-')}" not in argv:
                setattr(args, k, v)
    summary = train(args)
    if summary["rank"] == 0:
        print(
            json.dumps(
                {k: v for k, v in summary.items() if k not in ("losses", "grad_norms")}
                | {
                    "final_loss": summary["losses"][-1] if summary["losses"] else None,
                    "losses": summary["losses"],
                    "grad_norms": summary["grad_norms"],
                }
            ),
            flush=True,
        )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
