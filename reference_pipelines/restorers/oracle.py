"""The ``oracle`` restorer: ground-truth frames at the clip's cameras, a stand-in for a perfect video model.

It calls a scene oracle ``fn(K, w2c, height, width) -> (rgb, depth)`` with K (T, 3, 3) and w2c (T, 4, 4)
float64 numpy arrays in our conventions (OpenCV world-to-camera, pixel centres at j + 0.5) **in the dataset's
own world frame** (the frame of its ``sparse/0``), returning ``rgb`` (T, H, W, 3) float32 in [0, 1] and
``depth`` (T, H, W) float32 camera z-depth (0 where empty). When the pipeline normalised the scene, pass the
:class:`~v2g.reference_pipelines.data.scene.SceneNormalization` and the restorer maps the clip's cameras back
before calling and the depth forward afterwards.

Its output is ground truth: every result built on it must be labelled "oracle"
(``RestoredClip.metadata["oracle"]`` is True), because no real restorer knows the scene this well.

``scale`` > 1 renders the frames at ``scale`` x the clip's size (the restorer ``oracle-2x``): a stand-in for a video
model whose output is larger than the trainer's renders (480 x 720 whatever the trainer's size). The cameras are
resized exactly under the pixel-centre convention (:meth:`v2g.Cameras.resize`), so the fine frames show the same
views; V2G's teacher then runs on them (``docs/core.md``, the teacher at the restorer's resolution).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from v2g.errors import ConfigError, ShapeError
from v2g.frames import check_restored_frames

from .protocol import ClipToRestore

__all__ = ["OracleFn", "OracleRestorer", "call_oracle", "load_callable", "load_oracle", "oracle_scale"]

OracleFn = Callable[[np.ndarray, np.ndarray, int, int], tuple[np.ndarray, np.ndarray]]
DEMO_ORACLE = "v2g.reference_pipelines.demo_scene.oracle:demo_oracle"
MAX_ORACLE_SCALE = 8


def oracle_scale(name: str) -> int | None:
    """The scale of an oracle restorer name: ``"oracle"`` -> 1, ``"oracle-2x"`` -> 2 (up to ``oracle-8x``), any
    other name -> None."""
    if name == "oracle":
        return 1
    head, sep, tail = name.partition("-")
    if head == "oracle" and sep and tail.endswith("x") and tail[:-1].isdigit():
        if 1 <= int(tail[:-1]) <= MAX_ORACLE_SCALE:
            return int(tail[:-1])
    return None


def load_oracle(spec: str) -> OracleFn:
    """Import ``"package.module:callable"`` (``--oracle MODULE:CALLABLE``) and return the callable.

    ``"demo"`` is short for the demo scene's ray caster.

    Raises:
        ConfigError: ``spec`` is not ``MODULE:CALLABLE``, the module cannot be imported, it has no such
            attribute, or the attribute is not callable.
    """
    return load_callable(DEMO_ORACLE if spec == "demo" else spec, caller="load_oracle")


def load_callable(spec: str, *, caller: str = "load_callable") -> Callable[..., Any]:
    """Import ``"package.module:attr.path"`` and return it; errors name ``caller`` (see load_oracle)."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(
            f"{caller}: expected 'MODULE:CALLABLE' (e.g. {DEMO_ORACLE!r}), got {spec!r}.", actual=spec
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ConfigError(
            f"{caller}: cannot import module {module_name!r} from {spec!r} ({e}); is it on PYTHONPATH?",
            actual=spec,
        ) from e
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"{caller}: module {module_name!r} has no attribute {attr!r}.", actual=spec)
        obj = getattr(obj, part)
    if not callable(obj):
        raise ConfigError(f"{caller}: {spec!r} is a {type(obj).__name__}, not a callable.", actual=spec)
    return obj


def _oracle_name(fn: Any) -> str:
    return f"{getattr(fn, '__module__', '?')}:{getattr(fn, '__qualname__', type(fn).__name__)}"


def call_oracle(fn: OracleFn, K: Tensor, w2c: Tensor, height: int, width: int) -> tuple[Tensor, Tensor]:
    """Call an oracle and check its outputs; returns rgb (T, 3, H, W) and depth (T, 1, H, W) float32 tensors.

    The frames are validated like every restorer's (:func:`v2g.frames.check_restored_frames`: float in [0, 1]
    within a small tolerance, finite, not constant), then clipped to [0, 1]; depth must be finite wherever it
    is not 0 (0 = empty; negative values also count as empty).

    Raises:
        ShapeError: the oracle returned something other than an ``(rgb, depth)`` pair of arrays, arrays of the
            wrong shape, or integer (e.g. uint8) frames.
        InputError: NaN or 0..255 frames, a constant frame, or non-finite depth. Messages name the oracle, the
            frame and the fix.
    """
    T = int(K.shape[0])
    name = _oracle_name(fn)
    out = fn(K.detach().cpu().double().numpy(), w2c.detach().cpu().double().numpy(), int(height), int(width))
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        got = type(out).__name__ + (f" of {len(out)}" if isinstance(out, (tuple, list)) else "")
        raise ShapeError(
            f"oracle {name}: expected it to return a pair (rgb (T, H, W, 3) float in [0, 1], depth (T, H, W) "
            f"float, 0 = empty), got {got}; return both arrays.",
            expected="(rgb, depth)",
            actual=got,
        )
    try:
        rgb, depth = np.asarray(out[0]), np.asarray(out[1])
    except (TypeError, ValueError) as e:
        raise ShapeError(
            f"oracle {name}: its outputs are not arrays ({e}).", actual=type(out[0]).__name__
        ) from e
    if rgb.shape != (T, height, width, 3) or depth.shape != (T, height, width):
        raise ShapeError(
            f"oracle {name}: expected rgb {(T, height, width, 3)} and depth {(T, height, width)}, "
            f"got {rgb.shape} and {depth.shape}.",
            expected=((T, height, width, 3), (T, height, width)),
            actual=(rgb.shape, depth.shape),
        )
    if rgb.dtype.kind not in "biuf" or depth.dtype.kind != "f":
        raise ShapeError(
            f"oracle {name}: expected float rgb and float depth, got {rgb.dtype} and {depth.dtype}; return rgb "
            "as float32 in [0, 1] and depth as float32 scene units (0 = empty).",
            actual=(str(rgb.dtype), str(depth.dtype)),
        )
    rgb_t = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2)
    depth_t = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[:, None]
    check_restored_frames(rgb_t, source=f"oracle {name}", depth=depth_t, depth_valid=depth_t != 0)
    rgb_t = rgb_t.float().clamp(0.0, 1.0).contiguous()
    return rgb_t, torch.where(depth_t > 0, depth_t, torch.zeros_like(depth_t))


class OracleRestorer:
    """Ground-truth frames at the clip's cameras (see the module docstring).

    Args:
        oracle: a callable, a ``"MODULE:CALLABLE"`` string, or ``"demo"`` (default).
        normalization: the scene normalisation the pipeline applied (None: the clip's cameras are in the
            dataset frame).
        scale: the frames are ``scale`` x the clip's height and width (an integer in [1, 8]).
    """

    is_oracle = True

    def __init__(self, oracle: OracleFn | str = "demo", normalization: Any = None, scale: int = 1) -> None:
        self.oracle = load_oracle(oracle) if isinstance(oracle, str) else oracle
        if not callable(self.oracle):
            raise ConfigError(
                f"OracleRestorer: expected a callable or 'MODULE:CALLABLE', got {type(oracle).__name__}."
            )
        if isinstance(scale, bool) or not isinstance(scale, int) or not 1 <= scale <= MAX_ORACLE_SCALE:
            raise ConfigError(
                f"OracleRestorer: expected scale an integer in [1, {MAX_ORACLE_SCALE}], got {scale!r}.",
                expected=f"1..{MAX_ORACLE_SCALE}",
                actual=scale,
            )
        self.normalization = normalization
        self.scale = scale
        self.name = "oracle" if scale == 1 else f"oracle-{scale}x"

    def restore_with_depth(self, clip: ClipToRestore) -> tuple[Tensor, Tensor]:
        """Ground-truth frames (T, 3, s H, s W) and true z-depth (T, 1, s H, s W), in the clip's (pipeline)
        frame (s = :attr:`scale`)."""
        w2c = clip.w2c.double()
        if self.normalization is not None:
            w2c = self.normalization.w2c_to_dataset(w2c)
        height, width = clip.height * self.scale, clip.width * self.scale
        K = clip.K.double() * torch.tensor([self.scale, self.scale, 1.0], dtype=torch.float64).view(1, 3, 1)
        rgb, depth = call_oracle(self.oracle, K, w2c, height, width)
        if self.normalization is not None:
            depth = depth * float(self.normalization.scale)
        dev, dt = clip.frames.device, clip.frames.dtype
        return rgb.to(dev, dt), depth.to(dev, clip.depths.dtype)

    def restore(self, clip: ClipToRestore) -> Tensor:
        """Ground-truth frames (T, 3, s H, s W) in [0, 1]."""
        return self.restore_with_depth(clip)[0]
