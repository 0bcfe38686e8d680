"""Compact CPU storage of teacher flows: fp16 flow plus a quantised confidence that also encodes the mask.

At 480 x 720 one directed pair costs 2 x 2 bytes (flow) + 1 byte (confidence code) per pixel = 1.73 MB, below the
2 MB budget; a clip's frames never have to stay on the accelerator. :class:`TeacherCache` holds the records of all
clips to a RAM budget and memory-maps the rest from a folder.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from v2g.errors import ConfigError

__all__ = ["DEFAULT_CACHE_BUDGET", "TeacherCache", "TeacherRecord", "encode_confidence", "weight_table"]

_LEVELS = 254  # code 0 = invalid, codes 1..255 = confidence 0..1


def encode_confidence(valid: torch.Tensor, confidence: torch.Tensor) -> torch.Tensor:
    """(…) bool mask and float confidence in [0, 1] -> uint8 codes (0 = invalid, else 1 + round(254 C))."""
    code = 1 + torch.round(confidence.clamp(0, 1) * _LEVELS)
    return torch.where(valid, code, torch.zeros_like(code)).to(torch.uint8)


def weight_table(
    gamma: float, *, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """(256,) ``C^gamma`` for every confidence code, 0 for the invalid code 0: the decoder of
    :func:`encode_confidence` (``gamma = 1`` gives C itself; one lookup replaces a pow per pixel)."""
    codes = torch.arange(256, dtype=torch.float64)
    table = torch.where(codes > 0, ((codes - 1).clamp_min(0) / _LEVELS) ** gamma, 0.0)
    return table.to(device=device, dtype=dtype)


@dataclass
class TeacherRecord:
    """Teacher of one directed frame pair (i -> j) of one clip, on the CPU.

    Attributes:
        flow: (2, H, W) float16 flow in pixels of the clip's frames (0 where invalid).
        code: (1, H, W) uint8 confidence codes (:func:`encode_confidence`).
    """

    flow: torch.Tensor
    code: torch.Tensor

    @classmethod
    def pack(cls, flow: torch.Tensor, valid: torch.Tensor, confidence: torch.Tensor) -> TeacherRecord:
        """From (2, H, W) flow, (1, H, W) valid and confidence; invalid flow values are zeroed before fp16."""
        flow = torch.where(valid, flow, torch.zeros_like(flow))
        return cls(
            flow.detach().to("cpu", torch.float16).contiguous(),
            encode_confidence(valid.cpu(), confidence.detach().cpu()).contiguous(),
        )

    def weights_and_target(self, grid: torch.Tensor, lut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The fast path's inputs: (1, 1, H, W) ``M^T C^gamma`` and (1, 2, H, W) landing points ``p + F^T``.

        Args:
            grid: (1, 2, H, W) pixel centres (:func:`v2g.pixel_grid`) on the target device and dtype.
            lut: (256,) weight per confidence code (:func:`weight_table`), same device and dtype.
        """
        flow, code = self.flow, self.code
        if grid.device.type == "cuda" and not flow.is_pinned():
            # memory-mapped (spilled) records: stage through page-locked memory so the copy stays asynchronous
            flow, code = flow.pin_memory(), code.pin_memory()
        code = code.to(grid.device, non_blocking=True)
        weight = lut[code.long()].unsqueeze(0)
        target = flow.to(grid.device, non_blocking=True).to(grid.dtype).unsqueeze(0) + grid
        return weight, target

    @property
    def nbytes(self) -> int:
        return self.flow.numel() * self.flow.element_size() + self.code.numel()


DEFAULT_CACHE_BUDGET = 1 << 30
"""Default RAM budget of the teacher cache: 1 GiB (three 49-frame 480 x 720 clips; a GSFixer round has seven)."""


class _ClipStore:
    """The records of one clip: in RAM (optionally pinned) or in two memory-mapped files (flows, codes)."""

    def __init__(self, count: int, height: int, width: int, *, path: Path | None, pin: bool) -> None:
        self.records: dict[tuple[int, int], TeacherRecord] = {}
        self.path = path
        self.pin = pin
        self._rows = 0
        if path is not None:
            self._flows = np.memmap(
                path.with_suffix(".flow"),
                dtype=np.float16,
                mode="w+",
                shape=(max(count, 1), 2, height, width),
            )
            self._codes = np.memmap(
                path.with_suffix(".code"), dtype=np.uint8, mode="w+", shape=(max(count, 1), 1, height, width)
            )

    def put(self, key: tuple[int, int], record: TeacherRecord) -> None:
        if self.path is None:
            if self.pin:  # page-locked, so that the per-step host-to-device copy is asynchronous
                record = TeacherRecord(record.flow.pin_memory(), record.code.pin_memory())
        else:
            row = self._rows
            self._rows += 1
            self._flows[row] = record.flow.numpy()
            self._codes[row] = record.code.numpy()
            record = TeacherRecord(torch.from_numpy(self._flows[row]), torch.from_numpy(self._codes[row]))
        self.records[key] = record

    @property
    def nbytes(self) -> int:
        return sum(r.nbytes for r in self.records.values())

    def delete(self) -> None:
        self.records.clear()
        if self.path is not None:
            self._flows = self._codes = None  # type: ignore[assignment]
            for suffix in (".flow", ".code"):
                self.path.with_suffix(suffix).unlink(missing_ok=True)


class TeacherCache:
    """The teacher records of all stored clips, held to a RAM budget; clips past it are memory-mapped from disk.

    A clip is stored whole: in RAM while the RAM part stays within ``budget_bytes``, otherwise in two files (fp16
    flows, uint8 codes) of ``spill_dir`` that the operating system pages in when a pair is drawn. Without a
    ``spill_dir``, a private temporary folder is created on the first spill (with one warning naming it) and removed
    with the cache.

    Args:
        budget_bytes: RAM budget in bytes (default 1 GiB); ``None`` means no budget (everything in RAM).
        spill_dir: folder for the memory-mapped files; choose a fast local disk. The files are deleted when their clip
            is dropped and when the cache is garbage-collected.
    """

    def __init__(
        self, budget_bytes: int | None = DEFAULT_CACHE_BUDGET, spill_dir: str | os.PathLike[str] | None = None
    ) -> None:
        if budget_bytes is not None and not (isinstance(budget_bytes, int) and budget_bytes >= 0):
            raise ConfigError(
                f"TeacherCache: expected budget_bytes to be an int >= 0 or None, got {budget_bytes!r}.",
                expected="int >= 0 or None",
                actual=budget_bytes,
            )
        self.budget_bytes = budget_bytes
        self._spill_dir = Path(spill_dir) if spill_dir is not None else None
        self._stores: dict[str, _ClipStore] = {}
        self._serial = 0
        self._finalizer: weakref.finalize | None = None

    def _spill_path(self) -> Path:
        if self._spill_dir is None:
            self._spill_dir = Path(tempfile.mkdtemp(prefix="v2g-teacher-"))
            self._finalizer = weakref.finalize(self, shutil.rmtree, str(self._spill_dir), True)
            warnings.warn(
                f"v2g: the teacher cache exceeds its RAM budget of {(self.budget_bytes or 0) / 2**20:.0f} MiB; "
                f"further clips are memory-mapped from {self._spill_dir}. Pass spill_dir= (a fast local "
                "disk) to choose the folder, or cache_budget_bytes=None to keep everything in RAM.",
                ResourceWarning,
                stacklevel=4,
            )
        self._spill_dir.mkdir(parents=True, exist_ok=True)
        self._serial += 1
        path = self._spill_dir / f"v2g-teacher-{os.getpid()}-{id(self):x}-{self._serial}"
        if self._finalizer is None:  # a host-named folder: remove only our own files
            self._finalizer = weakref.finalize(
                self, _remove_files, str(self._spill_dir), f"v2g-teacher-{os.getpid()}-{id(self):x}-"
            )
        return path

    def open_clip(
        self, clip_id: str, count: int, height: int, width: int, *, pin: bool = False
    ) -> _ClipStore:
        """A new, empty store for ``count`` records of ``height`` x ``width`` (replacing ``clip_id``'s)."""
        self.drop(clip_id)
        need = count * height * width * 5
        fits = self.budget_bytes is None or self.ram_nbytes() + need <= self.budget_bytes
        store = _ClipStore(count, height, width, path=None if fits else self._spill_path(), pin=pin)
        self._stores[clip_id] = store
        return store

    def records(self, clip_id: str) -> dict[tuple[int, int], TeacherRecord]:
        return self._stores[clip_id].records

    def drop(self, clip_id: str) -> None:
        store = self._stores.pop(clip_id, None)
        if store is not None:
            store.delete()

    def clear(self) -> None:
        for clip_id in list(self._stores):
            self.drop(clip_id)

    def ram_nbytes(self) -> int:
        """Bytes of records held in RAM."""
        return sum(s.nbytes for s in self._stores.values() if s.path is None)

    def spilled_nbytes(self) -> int:
        """Bytes of records in memory-mapped files."""
        return sum(s.nbytes for s in self._stores.values() if s.path is not None)

    def is_spilled(self, clip_id: str) -> bool:
        return self._stores[clip_id].path is not None


def release_freed_memory() -> None:
    """Returns freed heap pages to the operating system (glibc's ``malloc_trim``; a no-op elsewhere).

    Adding a clip allocates and frees about 0.5 GB of transient tensors at 480 x 720 between the records it keeps;
    glibc keeps such freed pages mapped, so without this the process's resident memory grows by about that much per
    clip although the cache stays within its budget.
    """
    global _MALLOC_TRIM
    if _MALLOC_TRIM is None:
        try:
            _MALLOC_TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):  # not glibc (macOS, Windows, musl)
            _MALLOC_TRIM = False
    if _MALLOC_TRIM:
        _MALLOC_TRIM(0)


_MALLOC_TRIM: Any = None  # the resolved libc function (False when there is none), looked up on first use


def _remove_files(folder: str, prefix: str) -> None:
    for path in Path(folder).glob(prefix + "*"):
        path.unlink(missing_ok=True)
