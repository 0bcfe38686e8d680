"""Atomic file writes for run folders, with the permissions of an ordinary ``open()``.

Every file of a run folder that a later step depends on is written atomically: to a temporary file in the same
folder, flushed and fsynced, then moved over the target with ``os.replace`` (atomic on POSIX and Windows). A run killed
at any moment leaves either the previous file or the new one, never a torn file.

``tempfile.mkstemp`` creates its file with mode 0600 (private). A run folder is meant to be shared (viewers, other
users of a cluster), so the file gets ``0666 & ~umask`` before it is moved into place, the mode ``open(path, "w")``
would have given (0644 under the usual umask 022).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "default_file_mode"]


def default_file_mode() -> int:
    """``0o666 & ~umask``: the mode a plain ``open(path, "w")`` creates a file with.

    The umask can only be read by setting it; it is restored at once (process-wide, so not safe against another
    thread creating files in the same instant, which the pipeline never does while writing a run folder).
    """
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: str | Path, write: Callable[[str], object], suffix: str = ".tmp") -> None:
    """Create ``path`` atomically through ``write(tmp_path)``, which writes the whole file at ``tmp_path``.

    The temporary file lies in the target's folder (so ``os.replace`` is atomic) and ends with ``suffix`` (writers
    such as ffmpeg choose the container by the extension). It is fsynced, given :func:`default_file_mode`, then
    moved over ``path``; on any error it is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))
