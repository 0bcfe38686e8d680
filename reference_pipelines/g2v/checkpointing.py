"""Training checkpoints that hold what training changed: the trainable parameters and their optimiser state.

Layout of ``<out>/checkpoints/step-NNNNNN/``::

    trainable.safetensors  the parameters with requires_grad (FP32 master weights), named as in G2VModel;
                           metadata: format, stage, step, the G2VConfig and the base's identity
    optimizer.safetensors  every tensor of the optimiser state, keyed "<parameter name>::<state key>";
                           metadata: the parameter groups (hyper-parameters and member names) as JSON
    deepspeed/             under DeepSpeed only: the engine's own checkpoint (ZeRO partitions of the
                           optimiser state), written without frozen parameters
    trainer.json           step, stage, epoch, micro-batches consumed in the epoch, layout, seed and the base's
                           identity; written last, so its presence marks a complete checkpoint

The frozen base (5B parameters at the real size) is never written: it is reloaded from its folder, and its
identity (path and SHA-256 of its tensors) is checked on resume. New G2V modules that stay frozen are
rebuilt deterministically (the ``ref_attn`` copies from the base, ``norm_cross`` at its LayerNorm init
until stage 2 trains it). :func:`rotate` keeps the newest ``keep_last`` checkpoints.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from v2g.errors import ConfigError, MissingWeightsError

from ._deps import require

__all__ = [
    "CKPT_FORMAT",
    "base_identity",
    "checkpoint_dirs",
    "latest_checkpoint",
    "load_optimizer",
    "load_trainable",
    "read_trainer_state",
    "rotate",
    "save_optimizer",
    "save_trainable",
    "trainable_names",
    "write_trainer_state",
]

CKPT_FORMAT = "g2v-train-1"
_STATE = "trainer.json"


def base_identity(transformer: nn.Module, path: str | Path | None) -> dict[str, Any]:
    """The identity of a pristine base transformer: its folder and the SHA-256 of its tensors.

    The hash covers every tensor's name, dtype, shape and bytes in state-dict order, so it does not depend on
    how the files were sharded. Call it before G2V modifies the model.
    """
    h = hashlib.sha256()
    n = 0
    for name, t in transformer.state_dict().items():
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}\n".encode())
        x = t.detach().contiguous().cpu()
        h.update(x.view(torch.uint8).numpy().tobytes() if x.numel() else b"")
        n += x.numel()
    return {"path": None if path is None else str(Path(path).resolve()), "sha256": h.hexdigest(), "numel": n}


def trainable_names(model: nn.Module) -> list[str]:
    """Names of the parameters with ``requires_grad``, in ``named_parameters`` order."""
    return [n for n, p in model.named_parameters() if p.requires_grad]


def save_trainable(model: nn.Module, path: str | Path, metadata: dict[str, str]) -> int:
    """Write the trainable parameters as safetensors; returns the number of tensors."""
    st = require("safetensors.torch", what="G2V checkpoints")
    sd = {n: p.detach().contiguous().cpu() for n, p in model.named_parameters() if p.requires_grad}
    st.save_file(sd, str(path), metadata={"format": CKPT_FORMAT, **metadata})
    return len(sd)


def load_trainable(model: nn.Module, path: str | Path) -> dict[str, str]:
    """Load a :func:`save_trainable` file into ``model`` (its tensors must be parameters of the model, of the
    same shapes); returns the file's metadata.

    Raises:
        MissingWeightsError: missing file, unknown parameter names or shapes that differ.
    """
    st = require("safetensors", what="G2V checkpoints")
    p = Path(path)
    if not p.is_file():
        raise MissingWeightsError(f"load_trainable: no checkpoint file at {str(p)!r}.")
    params = dict(model.named_parameters())
    with st.safe_open(str(p), framework="pt") as f:
        meta = f.metadata() or {}
        keys = list(f.keys())
        unknown = [k for k in keys if k not in params]
        if unknown:
            raise MissingWeightsError(
                f"load_trainable: {str(p)!r} holds {len(unknown)} tensors the model lacks (first: {unknown[:3]}); "
                "was it written with the same G2VConfig?"
            )
        with torch.no_grad():
            for k in keys:
                t = f.get_tensor(k)
                if t.shape != params[k].shape:
                    raise MissingWeightsError(
                        f"load_trainable: {k} is {tuple(t.shape)} in {str(p)!r}, {tuple(params[k].shape)} in the model."
                    )
                params[k].copy_(t)
    return dict(meta)


def save_optimizer(optimizer: torch.optim.Optimizer, names: dict[int, str], path: str | Path) -> None:
    """Write an optimiser's state (tensors) and groups (JSON metadata) keyed by parameter name.

    Args:
        names: ``id(parameter) -> name``.
    """
    st = require("safetensors.torch", what="G2V checkpoints")
    tensors: dict[str, Tensor] = {}
    groups = []
    for g in optimizer.param_groups:
        groups.append(
            {**{k: v for k, v in g.items() if k != "params"}, "params": [names[id(p)] for p in g["params"]]}
        )
        for p in g["params"]:
            for k, v in optimizer.state.get(p, {}).items():
                if not isinstance(v, Tensor):
                    raise ConfigError(
                        f"save_optimizer: state {k!r} of {names[id(p)]} is not a tensor ({type(v)})."
                    )
                tensors[f"{names[id(p)]}::{k}"] = v.detach().contiguous().cpu()
    st.save_file(tensors, str(path), metadata={"format": CKPT_FORMAT, "param_groups": json.dumps(groups)})


def load_optimizer(optimizer: torch.optim.Optimizer, names: dict[int, str], path: str | Path) -> None:
    """Restore :func:`save_optimizer` output into an optimiser over the same named parameters.

    Raises:
        MissingWeightsError: the file is missing or its groups name other parameters.
    """
    st = require("safetensors", what="G2V checkpoints")
    p = Path(path)
    if not p.is_file():
        raise MissingWeightsError(f"load_optimizer: no optimiser state at {str(p)!r}.")
    with st.safe_open(str(p), framework="pt") as f:
        saved_groups = json.loads((f.metadata() or {})["param_groups"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open is not a dict
    live = [[names[id(q)] for q in g["params"]] for g in optimizer.param_groups]
    if live != [g["params"] for g in saved_groups]:
        raise MissingWeightsError(
            f"load_optimizer: {str(p)!r} was written for other parameter groups; resume with the same stage, "
            "G2VConfig and --train-ref-attention."
        )
    sd = optimizer.state_dict()
    by_name: dict[str, dict[str, Tensor]] = {}
    for key, t in tensors.items():
        name, k = key.rsplit("::", 1)
        by_name.setdefault(name, {})[k] = t
    state = {}
    for gi, g in enumerate(sd["param_groups"]):
        for idx, name in zip(g["params"], live[gi]):
            if name in by_name:
                state[idx] = by_name[name]
        g.update({k: v for k, v in saved_groups[gi].items() if k != "params"})
    sd["state"] = state
    optimizer.load_state_dict(sd)


def write_trainer_state(ckpt: Path, state: dict[str, Any]) -> None:
    (ckpt / _STATE).write_text(json.dumps({"format": CKPT_FORMAT, **state}, indent=1))


def read_trainer_state(ckpt: Path) -> dict[str, Any]:
    """The ``trainer.json`` of a complete checkpoint.

    Raises:
        MissingWeightsError: ``ckpt`` is not a complete checkpoint.
    """
    f = Path(ckpt) / _STATE
    if not f.is_file():
        raise MissingWeightsError(f"train: no resumable checkpoint at {str(ckpt)!r} (no {_STATE}).")
    return json.loads(f.read_text())


def checkpoint_dirs(out: Path) -> list[Path]:
    """Complete checkpoints under ``out/checkpoints``, oldest first."""
    cks = sorted((Path(out) / "checkpoints").glob("step-*"), key=lambda p: int(p.name.split("-")[1]))
    return [c for c in cks if (c / _STATE).is_file()]


def latest_checkpoint(out: Path) -> Path | None:
    cks = checkpoint_dirs(out)
    return cks[-1] if cks else None


def rotate(out: Path, keep_last: int) -> list[Path]:
    """Delete all but the newest ``keep_last`` complete checkpoints (0 keeps all); returns the deleted ones."""
    if keep_last <= 0:
        return []
    old = checkpoint_dirs(out)[:-keep_last]
    for c in old:
        shutil.rmtree(c)
    return old
