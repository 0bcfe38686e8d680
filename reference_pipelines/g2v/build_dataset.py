"""Build a G2V training set from rendered/real clip pairs (paper section 4.1).

Input: a folder of raw clip files ``<raw>/*.pt``, each a dict saved with ``torch.save``::

    rendered   (T, 3, H, W) [0, 1]  3DGS render along a trajectory of a scene reconstructed from 3/6/9 views
    real       (T, 3, H, W) [0, 1]  the aligned real video (frames 0 and T-1 are the endpoint references)
    depths     (T, 1, H, W)         rendered z-depth
    alphas     (T, 1, H, W)         rendered opacity (optional)
    K, w2c     (T, 3, 3), (T, 4, 4) the trajectory's cameras (OpenCV, px)
    caption    str                  (optional; else an empty prompt)
    scene, n_views  str, int        (optional labels)

The reference pipeline produces these by reconstructing each DL3DV scene at 3/6/9 views (7,000 iterations)
and rendering two non-overlapping 49-frame clips along the real camera path
(:func:`raw_clips_from_reconstruction`; save each with ``torch.save``). This script turns each into the
precomputed tensors of :mod:`.data` with the frozen models (VAE, DINOv2, monocular depth, flow teacher, T5).

Usage::

    python -m v2g.reference_pipelines.g2v.build_dataset --raw RAW --out DATA \
        --base CogVideoX-5b-I2V --dino dinov2-large [--depth-model Depth-Anything-V2-Large-hf]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from v2g.errors import ConfigError, MissingWeightsError, ShapeError

from .conditions import latent_frame_indices
from .data import ShardWriter
from .pipeline import PROMPT_SUFFIX, G2VPipeline

__all__ = ["build_clip", "build_dataset", "clip_windows", "main", "raw_clips_from_reconstruction"]


def clip_windows(num_images: int, num_frames: int = 49, num_clips: int = 2) -> list[list[int]]:
    """Non-overlapping windows of ``num_frames`` image indices along an ordered capture (DL3DV's video order).

    The capture is cut into ``num_clips`` equal spans; each window starts at its span's start and takes every
    ``stride``-th image, with the largest stride that fits (dense videos are subsampled, as in GSFixer).

    Raises:
        ConfigError: fewer than ``num_clips * num_frames`` images.
    """
    span = num_images // max(num_clips, 1)
    if num_clips < 1 or span < num_frames:
        raise ConfigError(
            f"clip_windows: {num_images} images cannot hold {num_clips} non-overlapping clips of {num_frames} "
            "frames; use fewer clips or frames."
        )
    stride = max(1, (span - 1) // (num_frames - 1)) if num_frames > 1 else 1
    return [[k * span + stride * t for t in range(num_frames)] for k in range(num_clips)]


@torch.no_grad()
def raw_clips_from_reconstruction(
    trainer: Any, scene: Any, *, n_views: int, num_frames: int = 49, num_clips: int = 2, scene_name: str = ""
) -> list[dict[str, Any]]:
    """Raw clip pairs from a sparse-view reconstruction: renders along the real capture path + the real
    frames.

    Args:
        trainer: the pipeline's ``SceneTrainer`` after optimising from ``n_views`` views (paper: 7,000
            iterations at 3, 6 or 9 views); only ``trainer.render(K, w2c, width, height)`` is used, returning
            ``.rgb``, ``.depth``, ``.alpha`` (C, ., H, W).
        scene: the ``SceneData`` (``K``, ``w2c``, ``height``, ``width``, ``image(i)``), images in capture
            order.
        n_views: the number of training views (a label).
        num_frames: T per clip (49).
        num_clips: clips per scene (2, non-overlapping).

    Returns:
        Raw clip dicts in the format :func:`build_clip` reads.
    """
    out = []
    for k, idx in enumerate(clip_windows(len(scene.K), num_frames, num_clips)):
        K, w2c = scene.K[idx], scene.w2c[idx]
        rgb, depth, alpha = [], [], []
        for i in range(0, len(idx), 7):
            r = trainer.render(K[i : i + 7], w2c[i : i + 7], scene.width, scene.height)
            rgb.append(r.rgb.clamp(0, 1).cpu())
            depth.append(r.depth.cpu())
            alpha.append(r.alpha.cpu())
        real = torch.stack([scene.image(i) for i in idx])
        out.append(
            {
                "rendered": torch.cat(rgb),
                "real": real,
                "depths": torch.cat(depth),
                "alphas": torch.cat(alpha),
                "K": K.clone(),
                "w2c": w2c.clone(),
                "scene": scene_name,
                "n_views": int(n_views),
                "clip_index": k,
                "frame_indices": idx,
            }
        )
    return out


@torch.no_grad()
def build_clip(pipe: G2VPipeline, raw: dict[str, Any]) -> dict[str, Tensor]:
    """The precomputed training tensors of one raw clip (see :mod:`.data`), using ``pipe``'s frozen
    components."""
    for k in ("rendered", "real", "depths", "K", "w2c"):
        if k not in raw:
            raise ShapeError(f"build_clip: the raw clip lacks {k!r}; needs rendered, real, depths, K, w2c.")
    rendered, real = raw["rendered"].float(), raw["real"].float()
    if rendered.shape != real.shape:
        raise ShapeError(f"build_clip: rendered {tuple(rendered.shape)} and real {tuple(real.shape)} differ.")
    T = rendered.shape[0]
    latent_frame_indices(T)
    refs = torch.stack([real[0], real[-1]])
    control = rendered.clone()
    control[0], control[-1] = refs[0], refs[1]
    cond = pipe.conditions(
        rendered, raw["depths"].float(), raw.get("alphas"), (raw["K"].float(), raw["w2c"].float()), refs
    )
    if pipe.encode_prompt is None:
        raise MissingWeightsError("build_clip: the pipeline has no text encoder (needed for prompt_embeds).")
    text = pipe.encode_prompt([str(raw.get("caption", "")) + PROMPT_SUFFIX])[0]
    return {
        "target_latents": pipe.encode_video(real[None])[0],
        "control_latents": pipe.encode_video(control[None])[0],
        "cond": cond["cond"][0],
        "dino": cond["dino"][0],
        "coords": cond["coords"][0],
        "valid": cond["valid"][0],
        "prompt_embeds": text,
    }


def build_dataset(
    pipe: G2VPipeline, raw_files: list[Path], out: str | Path, *, clips_per_shard: int = 16
) -> Path:
    """Build the sharded dataset folder ``out`` (:mod:`.data`) from raw clip files; returns the index path.

    Also stores the text-encoder states of the empty prompt, which training substitutes for a dropped caption
    (classifier-free-guidance dropout).
    """
    if not raw_files:
        raise MissingWeightsError(
            f"build_dataset: no raw clips (*.pt) given; nothing to build in {str(out)!r}."
        )
    size, frames = None, None
    with ShardWriter(out, clips_per_shard=clips_per_shard) as writer:
        for f in sorted(raw_files):
            raw = torch.load(f, map_location="cpu", weights_only=False)
            tensors = build_clip(pipe, raw)
            size, frames = tuple(raw["rendered"].shape[-2:]), raw["rendered"].shape[0]
            meta = {
                "caption": raw.get("caption", ""),
                "scene": raw.get("scene", f.stem),
                "n_views": raw.get("n_views", 0),
            }
            writer.add(f.stem, tensors, meta)
        null = pipe.encode_prompt([""])[0] if pipe.encode_prompt is not None else None
        return writer.close(ref_grid=pipe.dino.grid_hw, frames=int(frames), size=size, null_prompt=null)  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--raw", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--base", required=True, help="local CogVideoX-5B-I2V diffusers folder (VAE, T5)")
    p.add_argument("--dino", required=True, help="local DINOv2 folder")
    p.add_argument("--depth-model", default=None, help="local Depth-Anything-style folder (transformers)")
    p.add_argument(
        "--g2v-init", default=None, help="a G2V checkpoint whose config fixes DINO size (optional)"
    )
    p.add_argument("--clips-per-shard", type=int, default=16, help="clips per tar shard")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    a = p.parse_args(argv)
    from .restorer import default_teacher, load_components

    pipe = load_components(
        a.base, a.dino, a.depth_model, a.g2v_init, teacher=default_teacher(), device=a.device
    )
    print(build_dataset(pipe, list(a.raw.glob("*.pt")), a.out, clips_per_shard=a.clips_per_shard))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
