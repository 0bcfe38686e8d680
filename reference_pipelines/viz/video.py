"""H.264 mp4 that browsers play (``yuv420p``, ``+faststart``), written with imageio-ffmpeg (its wheel ships ffmpeg).

OpenCV's ``mp4v`` (MPEG-4 part 2) plays in desktop players but not in browsers, so clips could not be embedded in the
bench report. yuv420p needs even sizes: odd frames are padded by one edge row / column (no resampling).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from v2g.errors import MissingDependencyError, ShapeError

from ..files import atomic_write

__all__ = ["read_video", "write_video"]


def _ffmpeg() -> Any:
    try:
        import imageio_ffmpeg  # type: ignore[import-untyped]
    except ImportError as e:
        raise MissingDependencyError(
            "write_video: H.264 clips need imageio-ffmpeg; install the pipeline extra: pip install 'v2g[pipeline]'."
        ) from e
    return imageio_ffmpeg


def write_video(path: str | Path, frames: Any, fps: int = 8, crf: int = 18) -> Path:
    """Write frames (T, 3, H, W) in [0, 1] (tensor or array) as an H.264 mp4 at ``path``, atomically.

    Args:
        path: the target ``.mp4``.
        frames: (T, 3, H, W) RGB in [0, 1]; T >= 1.
        fps: frames per second.
        crf: x264 quality (0 lossless .. 51; 18 is visually lossless).
    """
    if hasattr(frames, "detach"):
        frames = frames.detach().float().clamp(0, 1).cpu().numpy()
    a = np.asarray(frames, dtype=np.float32)
    if a.ndim != 4 or a.shape[1] != 3 or a.shape[0] < 1:
        raise ShapeError(
            f"write_video: expected frames (T, 3, H, W) with T >= 1, got shape {a.shape}.",
            expected="(T, 3, H, W)",
            actual=a.shape,
        )
    data = (np.clip(a, 0, 1).transpose(0, 2, 3, 1) * 255.0 + 0.5).astype(np.uint8)
    h, w = data.shape[1:3]
    data = np.pad(data, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    ffmpeg = _ffmpeg()

    def write(tmp: str) -> None:
        gen = ffmpeg.write_frames(
            tmp,
            (data.shape[2], data.shape[1]),
            fps=fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=2,
            output_params=["-crf", str(crf), "-movflags", "+faststart"],
            ffmpeg_log_level="error",
        )
        gen.send(None)
        for frame in data:
            gen.send(np.ascontiguousarray(frame))
        gen.close()

    atomic_write(path, write, suffix=".mp4")
    return Path(path)


def read_video(path: str | Path) -> tuple[np.ndarray, dict[str, Any]]:
    """Decode an mp4: frames (T, H, W, 3) uint8 and ffmpeg's stream metadata (``codec``, ``fps``, ``size``...)."""
    ffmpeg = _ffmpeg()
    reader = ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    w, h = meta["size"]
    frames = [np.frombuffer(f, dtype=np.uint8).reshape(h, w, 3) for f in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8), meta
