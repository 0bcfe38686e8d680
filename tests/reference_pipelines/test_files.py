"""Atomic writes create files with the mode of a plain ``open()`` (``0666 & ~umask``), not mkstemp's 0600."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from v2g.reference_pipelines.files import (
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    default_file_mode,
)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


@pytest.mark.parametrize("umask, expected", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)])
def test_atomic_write_honours_the_umask(tmp_path: Path, umask: int, expected: int) -> None:
    old = os.umask(umask)
    try:
        assert default_file_mode() == expected
        atomic_write_bytes(tmp_path / "a.bin", b"\x00\x01")
        atomic_write_text(tmp_path / "sub" / "b.json", "{}")
        assert os.umask(umask) == umask  # reading the mode left the umask as it was
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.bin") == expected and _mode(tmp_path / "sub" / "b.json") == expected
    assert (tmp_path / "a.bin").read_bytes() == b"\x00\x01" and (
        tmp_path / "sub" / "b.json"
    ).read_text() == "{}"


def test_atomic_write_failure_leaves_target_and_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "x.txt"
    atomic_write_text(target, "old")

    def boom(tmp: str) -> None:
        Path(tmp).write_text("half")
        raise RuntimeError("writer failed")

    with pytest.raises(RuntimeError, match="writer failed"):
        atomic_write(target, boom)
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["x.txt"]


def test_run_folder_files_have_the_default_mode(tiny_run: Path) -> None:
    """PLY, checkpoint, config, metrics and every clip of a trained run: 0666 & ~umask (0644 under umask 022)."""
    files = [tiny_run / n for n in ("point_cloud.ply", "checkpoint.pt", "config.json", "metrics.json")]
    clips = sorted((tiny_run / "clips").glob("*.mp4"))
    assert clips, "the tiny run restored no clip"
    for f in files + clips:
        assert _mode(f) == default_file_mode(), f"{f.name}: mode {oct(_mode(f))}"
