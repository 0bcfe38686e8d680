"""Atomic writes and checkpoint files (the resume-equivalence test lives with the trainer tests)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from v2g.reference_pipelines.gs import checkpoint as ck

from v2g.errors import ConfigError


def test_save_load_round_trip(tmp_path: Path) -> None:
    payload = {"step": 3, "t": torch.arange(4.0), "rng": torch.Generator().manual_seed(1).get_state()}
    ck.save_checkpoint(tmp_path / "c.pt", payload)
    back = ck.load_checkpoint(tmp_path / "c.pt")
    assert back["step"] == 3 and back["version"] == ck.CHECKPOINT_VERSION
    torch.testing.assert_close(back["t"], payload["t"])


def test_a_failed_write_keeps_the_previous_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "c.pt"
    ck.save_checkpoint(target, {"step": 1})

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(ck.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        ck.save_checkpoint(target, {"step": 2})
    monkeypatch.undo()
    assert ck.load_checkpoint(target)["step"] == 1
    assert sorted(os.listdir(tmp_path)) == ["c.pt"]


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no checkpoint at .* drop --resume"):
        ck.load_checkpoint(tmp_path / "missing.pt")
    torch.save({"version": 99}, tmp_path / "old.pt")
    with pytest.raises(ConfigError, match="format version 99"):
        ck.load_checkpoint(tmp_path / "old.pt")


def test_atomic_text(tmp_path: Path) -> None:
    ck.atomic_write_text(tmp_path / "sub" / "a.json", "{}")
    assert (tmp_path / "sub" / "a.json").read_text() == "{}"


@pytest.mark.parametrize("damage", ["empty", "truncated", "bit_flip"])
def test_damaged_checkpoint_is_refused_clearly(tmp_path: Path, damage: str) -> None:
    target = tmp_path / "checkpoint.pt"
    ck.save_checkpoint(target, {"step": 7, "w": torch.arange(1000.0)})
    data = bytearray(target.read_bytes())
    if damage == "empty":
        data = bytearray()
    elif damage == "truncated":
        data = data[: len(data) // 2]
    else:  # one bit in the middle (the payload): an unreadable file or a checksum mismatch, never a silent load
        data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    with pytest.raises(ConfigError, match=r"is damaged \((unreadable|checksum mismatch)"):
        ck.load_checkpoint(target)
