"""Finding and checking a COLMAP model's files before pycolmap reads them.

pycolmap trusts its input: a truncated ``points3D.bin`` can make it loop forever, a truncated ``images.bin``
can load silently with invented values, and a missing file ends in an ``IndexError`` from C++. This module
finds the model folder, requires the three files of one format, and walks each binary file's records (the
layout of COLMAP's ``doc/format.rst``, little endian) so that a damaged file is named in a
:class:`ConfigError` before pycolmap sees it. The walk reads only the counts and lengths it needs, so it costs
a fraction of the load.

Binary records (``u64`` count first):
    - ``cameras.bin``: ``i32 camera_id, i32 model_id, u64 width, u64 height, f64 params[n(model)]``.
    - ``images.bin``: ``u32 image_id, f64 qvec[4], f64 tvec[3], u32 camera_id, name\\0, u64 n2d``, then
      ``n2d`` x ``(f64 x, f64 y, u64 point3D_id)``.
    - ``points3D.bin``: ``u64 id, f64 xyz[3], u8 rgb[3], f64 error, u64 n``, then ``n`` x ``(u32 image_id, u32
      point2D_idx)``.
"""

from __future__ import annotations

import struct
from functools import cache
from pathlib import Path

from v2g.errors import ConfigError

__all__ = ["MODEL_FILES", "check_binary_model", "find_model_dir"]

MODEL_FILES = ("cameras", "images", "points3D")
_FIX = (
    "re-export the model (`colmap model_converter --input_path MODEL --output_path ROOT/sparse/0 "
    "--output_type BIN`) or copy it again"
)


def find_model_dir(root: Path) -> tuple[Path, str]:
    """The model's folder (``root/sparse/0``, else ``root/sparse``) and format (``"bin"`` or ``"txt"``).

    Raises:
        ConfigError: no candidate folder holds a model file, or the first that does lacks one of the three
            files in that format (the message names the missing file).
    """
    for cand in (root / "sparse" / "0", root / "sparse"):
        for ext in ("bin", "txt"):
            if any((cand / f"{n}.{ext}").is_file() for n in MODEL_FILES):
                missing = [f"{n}.{ext}" for n in MODEL_FILES if not (cand / f"{n}.{ext}").is_file()]
                if missing:
                    raise ConfigError(
                        f"read_colmap: the COLMAP model in {cand} lacks {', '.join(missing)} (a model is "
                        f"cameras, images and points3D .{ext}); {_FIX}.",
                        expected=[f"{n}.{ext}" for n in MODEL_FILES],
                        actual=str(cand / missing[0]),
                    )
                return cand, ext
    raise ConfigError(
        f"read_colmap: no COLMAP model under {root / 'sparse' / '0'} "
        "(expected cameras/images/points3D .bin or .txt). "
        "Run COLMAP's mapper (or `colmap model_converter`) so that ROOT/sparse/0 holds the model.",
        expected=str(root / "sparse" / "0"),
        actual=None,
    )


@cache
def _num_params(model_id: int) -> int | None:
    """Parameters of COLMAP camera model ``model_id`` (None for an unknown id), from pycolmap itself."""
    import pycolmap

    try:
        model = pycolmap.CameraModelId(model_id)
        return len(pycolmap.Camera.create_from_model_id(1, model, 1.0, 1, 1).params)
    except (ValueError, TypeError, RuntimeError):
        return None


class _Reader:
    """Bounds-checked little-endian reads from one file's bytes; errors name the file and the record."""

    def __init__(self, path: Path) -> None:
        self.path, self.data, self.pos = path, path.read_bytes(), 0

    def fail(self, what: str) -> ConfigError:
        return ConfigError(
            f"read_colmap: {self.path} is damaged ({what}; the file has {len(self.data)} bytes): {_FIX}.",
            actual=str(self.path),
        )

    def skip(self, n: int, what: str) -> None:
        if n < 0 or self.pos + n > len(self.data):
            raise self.fail(f"it ends inside {what}")
        self.pos += n

    def u64(self, what: str) -> int:
        start = self.pos
        self.skip(8, what)
        return struct.unpack_from("<Q", self.data, start)[0]

    def i32(self, what: str) -> int:
        start = self.pos
        self.skip(4, what)
        return struct.unpack_from("<i", self.data, start)[0]

    def name(self, what: str) -> None:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise self.fail(f"it ends inside {what}")
        self.pos = end + 1

    def count(self, record_bytes: int, what: str) -> int:
        """A u64 count of records of at least ``record_bytes`` each that must fit in the rest of the file."""
        n = self.u64(f"the number of {what}")
        if n * record_bytes > len(self.data) - self.pos:
            raise self.fail(f"it announces {n} {what} that cannot fit")
        return n

    def end(self) -> None:
        if self.pos != len(self.data):
            raise self.fail(f"{len(self.data) - self.pos} bytes follow the last record")


def _check_cameras(path: Path) -> None:
    r = _Reader(path)
    for i in range(r.count(24, "cameras")):
        r.i32(f"camera {i}")
        model_id = r.i32(f"camera {i}")
        n = _num_params(model_id)
        if n is None:
            raise r.fail(f"camera {i} has the unknown model id {model_id}")
        r.skip(16 + 8 * n, f"camera {i}")
    r.end()


def _check_images(path: Path) -> None:
    r = _Reader(path)
    for i in range(r.count(73, "images")):
        r.skip(64, f"image {i}")
        r.name(f"the name of image {i}")
        r.skip(24 * r.u64(f"image {i}"), f"the keypoints of image {i}")
    r.end()


def _check_points(path: Path) -> None:
    r = _Reader(path)
    count = r.count(51, "points")
    data, size, pos, u64 = r.data, len(r.data), r.pos, struct.Struct("<Q").unpack_from
    for i in range(count):  # a tight loop: clouds have millions of points
        head = pos + 43
        if head + 8 > size:
            raise r.fail(f"it ends inside point {i}")
        pos = head + 8 + 8 * u64(data, head)[0]
        if pos > size:
            raise r.fail(f"it ends inside the track of point {i}")
    r.pos = pos
    r.end()


def check_binary_model(model_dir: Path) -> None:
    """Walk ``cameras.bin``, ``images.bin`` and ``points3D.bin`` of ``model_dir`` record by record.

    Raises:
        ConfigError: a file ends inside a record, announces more records than it can hold, has bytes after its
            last record, or names an unknown camera model; the message names the file and the fix.
    """
    _check_cameras(model_dir / "cameras.bin")
    _check_images(model_dir / "images.bin")
    _check_points(model_dir / "points3D.bin")
