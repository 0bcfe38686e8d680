"""Training checkpoints (and, re-exported from :mod:`..files`, the atomic writes of run folders).

A checkpoint is written atomically (:func:`..files.atomic_write_bytes`): a run killed at any moment leaves either the
previous checkpoint or the new one, never a torn file, so ``--resume`` always finds a consistent state.

A checkpoint (see :mod:`.corefine` for its contents) is written at the end of the initial phase and of every round,
before the next round starts (so a finished round is never lost), and every ``loop.checkpoint_every`` steps.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError

from ..files import atomic_write_bytes, atomic_write_text

__all__ = ["CHECKPOINT_NAME", "atomic_write_bytes", "atomic_write_text", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_VERSION = 2  # 2: the payload inside an envelope with its SHA-256


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """``torch.save`` ``payload`` to ``path`` atomically, inside an envelope with the format version and the
    SHA-256 of the serialised payload (checked by :func:`load_checkpoint`)."""
    inner = io.BytesIO()
    torch.save({"version": CHECKPOINT_VERSION, **payload}, inner)
    data = inner.getvalue()
    buf = io.BytesIO()
    torch.save(
        {"version": CHECKPOINT_VERSION, "sha256": hashlib.sha256(data).hexdigest(), "payload": data}, buf
    )
    atomic_write_bytes(Path(path), buf.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint` on the CPU, after checking its checksum.

    Raises:
        ConfigError: ``path`` does not exist (the message says how to start a fresh run), cannot be read (empty,
            truncated), fails its checksum, or has another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"load_checkpoint: no checkpoint at {path}; drop --resume to start a new run in that folder.",
            expected="an existing checkpoint file",
            actual=str(path),
        )
    damaged = (
        f"load_checkpoint: {path} is damaged ({{}}); delete it to restart the run from the beginning, or "
        "start a new run folder."
    )
    try:
        envelope = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # an empty or truncated file raises EOFError, RuntimeError or UnpicklingError
        raise ConfigError(damaged.format(f"unreadable: {type(e).__name__}"), actual=str(path)) from e
    if not isinstance(envelope, dict) or envelope.get("version") != CHECKPOINT_VERSION:
        version = envelope.get("version") if isinstance(envelope, dict) else None
        raise ConfigError(
            f"load_checkpoint: {path} has checkpoint format version {version!r}; this v2g reads "
            f"version {CHECKPOINT_VERSION}.",
            expected=CHECKPOINT_VERSION,
            actual=version,
        )
    data = envelope.get("payload")
    if not isinstance(data, bytes) or hashlib.sha256(data).hexdigest() != envelope.get("sha256"):
        raise ConfigError(damaged.format("checksum mismatch"), actual=str(path))
    return dict(torch.load(io.BytesIO(data), map_location="cpu", weights_only=False))
