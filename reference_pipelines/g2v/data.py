"""The G2V training-set format and its reader.

A dataset is a folder::

    <root>/index.json  {"format": "g2v-data-1", "ref_grid": [hr, wr], "frames": T, "size": [H, W],
                        "clips": [{"id", "file", "scene", "n_views", "caption"}, ...]}
    <root>/clips/<id>.safetensors  one clip: the tensors below (+ metadata "caption", "scene", "n_views")

Per-clip tensors (precomputed with frozen models; training touches only the transformer and the G2V modules):

    target_latents   (F, C, h, w)       VAE latent (x scaling factor, ``.mode()``) of the real clip
    control_latents  (F, C, h, w)       latent of the rendered clip, frames 0 and T-1 set to the real ones
    cond             (T, 4, H, W) f16   Q^F = [M^D, G^D, F_x, F_y] of the rendered clip
    dino             (2, M, C_dino)     DINOv2 patch tokens of the real endpoints
    coords           (2, F, gh, gw, 2)  endpoint correspondences (normalised)
    valid            (2, F, gh, gw) u8  their validity
    prompt_embeds    (L, text_dim)      text-encoder states of the caption (+ quality suffix), padded to L

Sources (paper section 4.1): scenes reconstructed from 3, 6 or 9 views, two non-overlapping 49-frame clips
each, paired with the aligned real video; see :mod:`.build_dataset`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset

from v2g.errors import ConfigError, MissingWeightsError, ShapeError

from ._deps import require

__all__ = ["CLIP_KEYS", "G2VClipDataset", "collate_clips", "write_clip", "write_index"]

CLIP_KEYS = ("target_latents", "control_latents", "cond", "dino", "coords", "valid", "prompt_embeds")
FORMAT = "g2v-data-1"


def write_clip(
    root: str | Path, clip_id: str, tensors: dict[str, Tensor], meta: dict[str, Any]
) -> dict[str, Any]:
    """Write one clip file and return its index entry.

    Raises:
        ShapeError: a required tensor is missing or the shapes disagree.
    """
    st = require("safetensors.torch", what="the G2V dataset")
    missing = [k for k in CLIP_KEYS if k not in tensors]
    if missing:
        raise ShapeError(f"write_clip: clip {clip_id!r} lacks {missing}; needs {list(CLIP_KEYS)}.")
    if tensors["target_latents"].shape != tensors["control_latents"].shape:
        raise ShapeError(
            f"write_clip: target_latents {tuple(tensors['target_latents'].shape)} and control_latents "
            f"{tuple(tensors['control_latents'].shape)} differ."
        )
    out = {k: tensors[k].detach().cpu().contiguous() for k in CLIP_KEYS}
    out["cond"] = out["cond"].half()
    out["valid"] = out["valid"].to(torch.uint8)
    path = Path(root) / "clips" / f"{clip_id}.safetensors"
    path.parent.mkdir(parents=True, exist_ok=True)
    st.save_file(out, str(path), metadata={k: str(v) for k, v in meta.items()})
    return {
        "id": clip_id,
        "file": f"clips/{clip_id}.safetensors",
        **{k: meta[k] for k in meta if k in ("scene", "n_views", "caption")},
    }


def write_index(
    root: str | Path,
    entries: list[dict[str, Any]],
    *,
    ref_grid: tuple[int, int],
    frames: int,
    size: tuple[int, int],
) -> Path:
    """Write ``index.json`` for the clips written with :func:`write_clip`."""
    path = Path(root) / "index.json"
    path.write_text(
        json.dumps(
            {
                "format": FORMAT,
                "clips": entries,
                "ref_grid": list(ref_grid),
                "frames": frames,
                "size": list(size),
            },
            indent=1,
        )
    )
    return path


class G2VClipDataset(Dataset):
    """Reads a G2V dataset folder.

    Args:
        root: the folder holding ``index.json``.

    Raises:
        MissingWeightsError: no ``index.json`` (the data is missing).
        ConfigError: an unknown format.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        idx = self.root / "index.json"
        if not idx.is_file():
            raise MissingWeightsError(
                f"G2VClipDataset: no index.json in {str(self.root)!r}; build one with "
                "python -m v2g.reference_pipelines.g2v.build_dataset (or pass --tiny)."
            )
        info = json.loads(idx.read_text())
        if info.get("format") != FORMAT:
            raise ConfigError(
                f"G2VClipDataset: {str(idx)!r} has format {info.get('format')!r}, expected {FORMAT!r}."
            )
        self.entries = info["clips"]
        self.ref_grid = tuple(info["ref_grid"])
        self.frames = int(info["frames"])
        self.size = tuple(info["size"])

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> dict[str, Tensor]:
        st = require("safetensors.torch", what="the G2V dataset")
        d = st.load_file(str(self.root / self.entries[i]["file"]))
        d["cond"] = d["cond"].float()
        d["valid"] = d["valid"].bool()
        return d


def collate_clips(items: list[dict[str, Tensor]]) -> dict[str, Tensor]:
    """Stack clips into a batch (every tensor gains a leading B)."""
    return {k: torch.stack([it[k] for it in items]) for k in CLIP_KEYS}
