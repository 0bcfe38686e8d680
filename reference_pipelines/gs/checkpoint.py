"""Training checkpoints (and, re-exported from :mod:`..files`, the atomic writes of run folders).

A checkpoint is written atomically (:func:`..files.atomic_write_bytes`): a run killed at any moment leaves either the
previous checkpoint or the new one, never a torn file, so ``--resume`` always finds a consistent state.

A checkpoint (see :mod:`.corefine` for its contents) is written at the end of the initial phase and of every round,
before the next round starts (so a finished round is never lost), and every ``loop.checkpoint_every`` steps.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError

from ..files import atomic_write_bytes, atomic_write_text

__all__ = ["CHECKPOINT_NAME", "atomic_write_bytes", "atomic_write_text", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_VERSION = 1


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """``torch.save`` ``payload`` (plus a format version) to ``path`` atomically."""
    buf = io.BytesIO()
    torch.save({"version": CHECKPOINT_VERSION, **payload}, buf)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint` on the CPU.

    Raises:
        ConfigError: ``path`` does not exist (the message says how to start a fresh run) or has another format
            version.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"load_checkpoint: no checkpoint at {path}; drop --resume to start a new run in that folder.",
            expected="an existing checkpoint file",
            actual=str(path),
        )
    payload = torch.load(path, map_location="cpu", weights_only=False)
    if payload.get("version") != CHECKPOINT_VERSION:
        raise ConfigError(
            f"load_checkpoint: {path} has checkpoint format version {payload.get('version')!r}; this v2g reads "
            f"version {CHECKPOINT_VERSION}.",
            expected=CHECKPOINT_VERSION,
            actual=payload.get("version"),
        )
    return payload
