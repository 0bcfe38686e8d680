"""The G2V training-set format: tar shards in the WebDataset layout, written and read with the standard library.

A dataset is a folder::

    <root>/index.json   {"format": "g2v-shards-1", "ref_grid": [hr, wr], "frames": T, "size": [H, W],
                         "num_clips": N, "null_prompt": "null_prompt.safetensors" | null,
                         "shards": [{"file": "shards/shard-000000.tar", "clips": n, "first": i0}, ...]}
    <root>/shards/shard-NNNNNN.tar   each clip as three members sharing its key (the WebDataset convention):
        <key>.json                   {"id", "scene", "n_views", "caption", "index"}
        <key>.tensors.safetensors    the tensors below except ``cond``
        <key>.cond.npz               Q^F as compressed uint8 codes (:mod:`.qf_codec`)
    <root>/null_prompt.safetensors   text-encoder states of the empty prompt (text dropout), optional

The manifest lists shards and their clip counts only, no per-clip entries: readers split shards among ranks
and workers (:mod:`.stream`) without a shared per-sample index. A clip's global index (its key for the
per-sample noise, :mod:`.randomness`) is its shard's ``first`` plus its position in the shard.

Per-clip tensors (precomputed with frozen models; training touches only the transformer and the G2V modules):

    target_latents   (F, C, h, w)       VAE latent (x scaling factor, ``.mode()``) of the real clip
    control_latents  (F, C, h, w)       latent of the rendered clip, frames 0 and T-1 set to the real ones
    cond             (T, 4, H, W)       Q^F = [M^D, G^D, F_x, F_y] of the rendered clip (uint8 codes on disk)
    dino             (2, M, C_dino)     DINOv2 patch tokens of the real endpoints
    coords           (2, F, gh, gw, 2)  endpoint correspondences (normalised)
    valid            (2, F, gh, gw) u8  their validity
    prompt_embeds    (L, text_dim)      text-encoder states of the caption (+ quality suffix), padded to L

Sources (paper section 4.1): scenes reconstructed from 3, 6 or 9 views, two non-overlapping 49-frame clips
each, paired with the aligned real video; see :mod:`.build_dataset`.
"""

from __future__ import annotations

import io
import json
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset

from v2g.errors import ConfigError, MissingWeightsError, ShapeError

from ._deps import require
from .qf_codec import decode_cond, encode_cond

__all__ = [
    "CLIP_KEYS",
    "FORMAT",
    "G2VClipDataset",
    "Manifest",
    "ShardWriter",
    "collate_clips",
    "read_manifest",
    "read_shard",
    "shard_keys",
]

CLIP_KEYS = ("target_latents", "control_latents", "cond", "dino", "coords", "valid", "prompt_embeds")
FORMAT = "g2v-shards-1"
_EXTS = (".tensors.safetensors", ".cond.npz", ".json")


def _check_clip(clip_id: str, tensors: dict[str, Tensor]) -> None:
    missing = [k for k in CLIP_KEYS if k not in tensors]
    if missing:
        raise ShapeError(f"ShardWriter.add: clip {clip_id!r} lacks {missing}; needs {list(CLIP_KEYS)}.")
    if tensors["target_latents"].shape != tensors["control_latents"].shape:
        raise ShapeError(
            f"ShardWriter.add: target_latents {tuple(tensors['target_latents'].shape)} and control_latents "
            f"{tuple(tensors['control_latents'].shape)} differ."
        )
    bad = [k for k in CLIP_KEYS if k != "valid" and not torch.isfinite(tensors[k].float()).all()]
    if bad:
        raise ShapeError(
            f"ShardWriter.add: clip {clip_id!r} has non-finite values in {bad}; fix the builder's inputs."
        )
    if any(s in clip_id for s in ("/", "\\")) or clip_id.endswith(_EXTS) or not clip_id:
        raise ConfigError(f"ShardWriter.add: clip id {clip_id!r} must be a non-empty file name without '/'.")


def _add_member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = 0  # reproducible shards
    tar.addfile(info, io.BytesIO(data))


class ShardWriter:
    """Writes clips into tar shards of ``clips_per_shard`` clips and the manifest (use as a context manager or
    call :meth:`close`).

    Args:
        root: the dataset folder (created).
        clips_per_shard: clips per shard (the last one may be shorter). Equal-sized shards let every rank and
            worker read whole shards.
    """

    def __init__(self, root: str | Path, *, clips_per_shard: int = 16) -> None:
        if clips_per_shard < 1:
            raise ConfigError(f"ShardWriter: clips_per_shard must be >= 1, got {clips_per_shard}.")
        self.root = Path(root)
        (self.root / "shards").mkdir(parents=True, exist_ok=True)
        self.clips_per_shard = int(clips_per_shard)
        self.shards: list[dict[str, Any]] = []
        self._tar: tarfile.TarFile | None = None
        self._count = 0

    def add(self, clip_id: str, tensors: dict[str, Tensor], meta: dict[str, Any]) -> int:
        """Append one clip; returns its global index.

        Raises:
            ShapeError: a required tensor is missing, shapes disagree or a value is not finite.
            ConfigError: an unusable clip id.
        """
        st = require("safetensors.torch", what="the G2V dataset")
        _check_clip(clip_id, tensors)
        if self._tar is None or self.shards[-1]["clips"] >= self.clips_per_shard:
            self._close_tar()
            name = f"shards/shard-{len(self.shards):06d}.tar"
            self._tar = tarfile.open(self.root / name, "w")  # noqa: SIM115 - open across add() calls
            self.shards.append({"file": name, "clips": 0, "first": self._count})
        rest = {k: tensors[k].detach().cpu().contiguous() for k in CLIP_KEYS if k != "cond"}
        rest["valid"] = rest["valid"].to(torch.uint8)
        index = self._count
        info = {
            "id": clip_id,
            "index": index,
            **{k: meta[k] for k in ("scene", "n_views", "caption") if k in meta},
        }
        _add_member(self._tar, f"{clip_id}.json", json.dumps(info).encode())
        _add_member(self._tar, f"{clip_id}.tensors.safetensors", st.save(rest))
        _add_member(self._tar, f"{clip_id}.cond.npz", encode_cond(tensors["cond"]))
        self.shards[-1]["clips"] += 1
        self._count += 1
        return index

    def _close_tar(self) -> None:
        if self._tar is not None:
            self._tar.close()
            self._tar = None

    def close(
        self,
        *,
        ref_grid: tuple[int, int],
        frames: int,
        size: tuple[int, int],
        null_prompt: Tensor | None = None,
    ) -> Path:
        """Finish the last shard and write ``index.json``; returns its path.

        Args:
            ref_grid: (hr, wr) DINOv2 patch grid of the references.
            frames: T, video frames per clip.
            size: (H, W) of the clips.
            null_prompt: (L, text_dim) states of the empty prompt (what text dropout substitutes), or None
                (dropout then zeroes the states).

        Raises:
            MissingWeightsError: no clip was added.
        """
        self._close_tar()
        if not self._count:
            raise MissingWeightsError(f"ShardWriter.close: no clips were added to {str(self.root)!r}.")
        null_name = None
        if null_prompt is not None:
            st = require("safetensors.torch", what="the G2V dataset")
            null_name = "null_prompt.safetensors"
            st.save_file(
                {"prompt_embeds": null_prompt.detach().cpu().contiguous()}, str(self.root / null_name)
            )
        path = self.root / "index.json"
        path.write_text(
            json.dumps(
                {
                    "format": FORMAT,
                    "ref_grid": list(ref_grid),
                    "frames": int(frames),
                    "size": list(size),
                    "num_clips": self._count,
                    "null_prompt": null_name,
                    "shards": self.shards,
                },
                indent=1,
            )
        )
        return path

    def __enter__(self) -> ShardWriter:  # noqa: PYI034
        return self

    def __exit__(self, *exc: object) -> None:
        self._close_tar()


@dataclass(frozen=True)
class Manifest:
    """A dataset's ``index.json``: shard files with clip counts and the clip geometry."""

    root: Path
    shards: tuple[dict[str, Any], ...]
    ref_grid: tuple[int, int]
    frames: int
    size: tuple[int, int]
    null_prompt: Tensor | None

    @property
    def num_clips(self) -> int:
        return sum(int(s["clips"]) for s in self.shards)

    @property
    def counts(self) -> list[int]:
        return [int(s["clips"]) for s in self.shards]


def read_manifest(root: str | Path) -> Manifest:
    """Read ``<root>/index.json``.

    Raises:
        MissingWeightsError: no ``index.json`` (the data is missing) or a listed shard is absent.
        ConfigError: an unknown format.
    """
    root = Path(root)
    idx = root / "index.json"
    if not idx.is_file():
        raise MissingWeightsError(
            f"G2V dataset: no index.json in {str(root)!r}; build one with "
            "python -m v2g.reference_pipelines.g2v.build_dataset (or pass --tiny)."
        )
    info = json.loads(idx.read_text())
    if info.get("format") != FORMAT:
        raise ConfigError(
            f"G2V dataset: {str(idx)!r} has format {info.get('format')!r}, expected {FORMAT!r}; rebuild it with "
            "build_dataset."
        )
    absent = [s["file"] for s in info["shards"] if not (root / s["file"]).is_file()]
    if absent:
        raise MissingWeightsError(f"G2V dataset: shards listed in {str(idx)!r} are missing: {absent[:3]}.")
    null = None
    if info.get("null_prompt"):
        st = require("safetensors.torch", what="the G2V dataset")
        null = st.load_file(str(root / info["null_prompt"]))["prompt_embeds"]
    return Manifest(
        root,
        tuple(info["shards"]),
        (int(info["ref_grid"][0]), int(info["ref_grid"][1])),
        int(info["frames"]),
        (int(info["size"][0]), int(info["size"][1])),
        null,
    )


def _decode(members: dict[str, bytes]) -> dict[str, Any]:
    st = require("safetensors.torch", what="the G2V dataset")
    d: dict[str, Any] = dict(st.load(members[".tensors.safetensors"]))
    d["cond"] = decode_cond(members[".cond.npz"])
    d["valid"] = d["valid"].bool()
    meta = json.loads(members[".json"])
    d["index"] = torch.tensor(int(meta["index"]))
    d["meta"] = meta
    return d


def _split_name(name: str) -> tuple[str, str]:
    for ext in _EXTS:
        if name.endswith(ext):
            return name[: -len(ext)], ext
    raise ConfigError(f"G2V dataset: unexpected shard member {name!r} (expected one of {_EXTS}).")


def shard_keys(tar: tarfile.TarFile) -> list[tuple[str, dict[str, tarfile.TarInfo]]]:
    """The clips of an open shard in file order: (key, {extension: member})."""
    groups: dict[str, dict[str, tarfile.TarInfo]] = {}
    for m in tar.getmembers():
        key, ext = _split_name(m.name)
        groups.setdefault(key, {})[ext] = m
    return list(groups.items())


def read_shard(path: str | Path, positions: list[int] | None = None) -> Iterator[dict[str, Any]]:
    """Decode clips of one shard, in the order of ``positions`` (indices into the shard; None = all, in file
    order). Only the requested members are read."""
    with tarfile.open(path, "r") as tar:
        keys = shard_keys(tar)
        for p in range(len(keys)) if positions is None else positions:
            key, members = keys[p]
            missing = [e for e in _EXTS if e not in members]
            if missing:
                raise MissingWeightsError(
                    f"G2V dataset: clip {key!r} in {str(path)!r} lacks members {missing}."
                )
            yield _decode({e: tar.extractfile(members[e]).read() for e in _EXTS})  # type: ignore[union-attr]


class G2VClipDataset(Dataset):
    """Random access to the clips of a sharded dataset (inspection and tests; training streams with
    :class:`.stream.G2VShardStream`).

    Args:
        root: the folder holding ``index.json``.
    """

    def __init__(self, root: str | Path) -> None:
        self.manifest = read_manifest(root)
        self.root = self.manifest.root
        self.ref_grid = self.manifest.ref_grid
        self.frames = self.manifest.frames
        self.size = self.manifest.size

    def __len__(self) -> int:
        return self.manifest.num_clips

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= i < len(self):
            raise IndexError(f"G2VClipDataset: index {i} outside [0, {len(self)}).")
        for s in self.manifest.shards:
            if i < s["first"] + s["clips"]:
                return next(read_shard(self.root / s["file"], [i - int(s["first"])]))
        raise IndexError(i)  # pragma: no cover - the counts cover every index


def collate_clips(items: list[dict[str, Any]]) -> dict[str, Tensor]:
    """Stack clips into a batch: every tensor of :data:`CLIP_KEYS` gains a leading B; ``index`` is (B,)."""
    out = {k: torch.stack([it[k] for it in items]) for k in CLIP_KEYS}
    out["index"] = torch.stack([torch.as_tensor(it["index"]) for it in items])
    return out
