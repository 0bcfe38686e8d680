"""Teacher flow estimators: the ``FlowTeacher`` protocol, OpenCV DIS (offline default) and a wrapper for learned models.

Convention:
    ``teacher(images_a, images_b) -> flow``: images (B, 3, H, W) float in [0, 1], flow (B, 2, H, W) float32 in pixels,
    forward (``p_b = p_a + flow(p_a)``), channel 0 = +x. Teachers are frozen: no gradients flow through them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F

from v2g._checks import check_map, check_pair
from v2g.errors import ConfigError, MissingWeightsError, ShapeError

__all__ = ["DISTeacher", "FlowTeacher", "TorchFlowTeacher"]


@runtime_checkable
class FlowTeacher(Protocol):
    """Anything that maps two image batches (B, 3, H, W) in [0, 1] to forward flow (B, 2, H, W) in pixels."""

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor: ...


def _to_gray_u8(images: torch.Tensor) -> list[np.ndarray]:
    """(B, 3, H, W) in [0, 1] -> B contiguous uint8 grey images (ITU-R 601 luma, as cv2.cvtColor)."""
    weights = torch.tensor([0.299, 0.587, 0.114], dtype=torch.float32, device=images.device).view(1, 3, 1, 1)
    gray = (images.detach().float().clamp(0, 1) * weights).sum(dim=1).mul(255.0).round().to(torch.uint8)
    return [np.ascontiguousarray(g) for g in gray.cpu().numpy()]


_DIS_PRESETS = {"ultrafast": 0, "fast": 1, "medium": 2}
_DIS_FINEST_SCALE = {"ultrafast": 2, "fast": 2, "medium": 1}  # OpenCV's preset values


def dis_finest_scale(preset: str, width: int, min_finest_width: int = 256) -> int:
    """The finest pyramid level DIS refines to at this image width.

    OpenCV's presets stop at a fixed level (MEDIUM: 1, i.e. half resolution), which suits their design size
    (Sintel, 1024 px) and the paper's 720 px clips, but leaves 8 px patches on a 64 px wide level for a 128 px
    clip. The preset's level is kept while that level is at least ``min_finest_width`` pixels wide, and lowered
    (towards full resolution) otherwise.

    Args:
        preset: ``"ultrafast"``, ``"fast"`` or ``"medium"``.
        width: image width in pixels.
        min_finest_width: the narrowest finest level accepted, in pixels.

    Returns:
        The level s (the finest flow is estimated at ``width / 2**s``).
    """
    s = _DIS_FINEST_SCALE[preset]
    while s > 0 and width / 2**s < min_finest_width:
        s -= 1
    return s


_DIS_PATCH = {"ultrafast": (8, 4), "fast": (8, 4), "medium": (8, 3)}  # OpenCV's preset (size, stride)
_MIN_DIS_PATCH = 4


def dis_patch(preset: str, width: int, min_finest_width: int = 256) -> tuple[int, int]:
    """Patch size and stride of DIS at this image width.

    Where even full resolution is narrower than ``min_finest_width`` (:func:`dis_finest_scale` reached level 0),
    OpenCV's 8 px patches cover a larger part of the image than at the presets' design size, and one patch spans
    depth edges and texture-free areas. The patch shrinks in proportion to the width,
    ``max(4, floor(8 w / min_finest_width))``, and the stride keeps the preset's overlap,
    ``max(1, floor(stride * patch / 8))``: at 128 px MEDIUM uses 4 px patches at stride 1 (measured on the bench's
    three scene kinds: teacher EPE -1 to -46 %, -29 % on average, see docs/core.md); at 256 px and above the presets are
    unchanged.

    Returns:
        ``(patch_size, patch_stride)`` in pixels of the finest level.
    """
    size, stride = _DIS_PATCH[preset]
    finest = width / 2 ** dis_finest_scale(preset, width, min_finest_width)
    if finest >= min_finest_width:
        return size, stride
    patch = max(_MIN_DIS_PATCH, min(size, int(size * width / min_finest_width)))
    return patch, max(1, (stride * patch) // size)


class DISTeacher:
    """OpenCV's Dense Inverse Search flow: a weights-free teacher that works offline.

    Args:
        preset: ``"ultrafast"``, ``"fast"`` or ``"medium"`` (default, the documented choice: 0.86 px EPE and
            about 50 ms at 480 x 720 on one core).
        min_finest_width: resolution adaption (:func:`dis_finest_scale`): the preset's finest pyramid level is
            lowered until it is at least this many pixels wide (default 256: the presets' own levels at 720 px,
            full resolution below 512 px; at 128 x 96 this halves the median error of MEDIUM on the demo
            scene's clips), and below that width the patches shrink with it (:func:`dis_patch`). ``None`` keeps
            OpenCV's preset at every size. 512 gives 256 px clips (a restorer at 2x of a 128 px trainer) the 4 px
            patches of 128 px: a more accurate teacher on all of the bench's scenes, a larger gain on its orbits
            and room, not on its forward-facing scene (docs/bench.md), so not the default.
        num_threads: pairs estimated concurrently (OpenCV releases the GIL); default: all cores.

    Example:
        >>> teacher = DISTeacher()
        >>> flow = teacher(frames[:-1], frames[1:])   # (T-1, 2, H, W)
    """

    def __init__(
        self, preset: str = "medium", *, min_finest_width: int | None = 256, num_threads: int | None = None
    ) -> None:
        if not isinstance(preset, str) or preset.lower() not in _DIS_PRESETS:
            raise ConfigError(
                f"DISTeacher: unknown preset {preset!r}; expected one of {sorted(_DIS_PRESETS)}.",
                expected=sorted(_DIS_PRESETS),
                actual=preset,
            )
        if min_finest_width is not None and not (isinstance(min_finest_width, int) and min_finest_width >= 1):
            raise ConfigError(
                f"DISTeacher: min_finest_width must be a positive int of pixels or None, got "
                f"{min_finest_width!r}.",
                expected="int >= 1 or None",
                actual=min_finest_width,
            )
        self.preset = preset.lower()
        self.min_finest_width = min_finest_width
        self.num_threads = max(1, num_threads or os.cpu_count() or 1)

    def _estimate(self, pair: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        import cv2  # imported here so that ``import v2g`` stays light

        dis = cv2.DISOpticalFlow_create(  # type: ignore[attr-defined]  # cv2 stubs lack it
            _DIS_PRESETS[self.preset]
        )
        if self.min_finest_width is not None:
            width = pair[0].shape[1]
            dis.setFinestScale(dis_finest_scale(self.preset, width, self.min_finest_width))
            patch, stride = dis_patch(self.preset, width, self.min_finest_width)
            dis.setPatchSize(patch)
            dis.setPatchStride(stride)
        return dis.calc(pair[0], pair[1], None)

    def describe(self) -> dict[str, Any]:
        """What determines this teacher's flows (for cache keys): preset, resolution adaption, rule version."""
        return {"teacher": "dis", "preset": self.preset, "min_finest_width": self.min_finest_width, "rule": 2}

    def estimate_gray(self, pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """Flows (H, W, 2) float32 for pairs of uint8 grey images; lets callers convert each frame once."""
        if self.num_threads == 1 or len(pairs) == 1:
            return [self._estimate(p) for p in pairs]
        with ThreadPoolExecutor(self.num_threads) as pool:
            return list(pool.map(self._estimate, pairs))

    def pairwise(self, frames: torch.Tensor, index_a: list[int], index_b: list[int]) -> torch.Tensor:
        """Flows ``frames[index_a[k]] -> frames[index_b[k]]`` (K, 2, H, W), converting each frame to grey once.

        An optional teacher method: the regularizer uses it, when present, for the many pairs of one clip.
        """
        check_map("DISTeacher.pairwise", "frames", frames, 3)
        used = sorted(set(index_a) | set(index_b))
        gray = dict(zip(used, _to_gray_u8(frames[used])))
        flows = self.estimate_gray([(gray[a], gray[b]) for a, b in zip(index_a, index_b)])
        return torch.from_numpy(np.stack(flows)).permute(0, 3, 1, 2).contiguous().to(frames.device)

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor:
        check_pair("DISTeacher", images_a, images_b, names=("images_a", "images_b"))
        flows = self.estimate_gray(list(zip(_to_gray_u8(images_a), _to_gray_u8(images_b))))
        out = torch.from_numpy(np.stack(flows)).permute(0, 3, 1, 2).contiguous()
        return out.to(images_a.device)


_NORMALISATIONS = {
    "minus_one_one": (0.5, 0.5),  # RAFT / WAFT / SEA-RAFT: 2 x - 1
    "zero_one": (0.0, 1.0),
    "zero_255": (0.0, 1.0 / 255.0),  # PWC-style uint8 range as float
    "imagenet": ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225)),
}


def _select_flow(output: Any) -> torch.Tensor:
    """Final flow from common model outputs: a tensor, a list of refinements (last), or a dict."""
    if isinstance(output, torch.Tensor):
        return output
    if isinstance(output, Mapping):
        for key in ("flow", "flow_final", "final", "flow_preds", "flows"):
            if key in output:
                return _select_flow(output[key])
    if isinstance(output, (list, tuple)) and output:
        return _select_flow(output[-1])
    raise ShapeError(
        "TorchFlowTeacher: cannot find the flow in the model output of type "
        f"{type(output).__name__}; pass output=callable to pick it."
    )


class TorchFlowTeacher:
    """Wraps a learned flow model (RAFT/WAFT-style) as a frozen teacher.

    The model is called as ``model(image1, image2, **call_kwargs)`` on images normalised as configured and padded
    (replicate, centred, as RAFT's InputPadder) to a multiple of ``stride``; its flow (the last refinement when it
    returns a list) is un-padded. It runs in eval mode under ``torch.inference_mode``.

    Args:
        model: the flow network; weights are the user's (v2g never downloads any).
        stride: padding multiple of the network (8 for RAFT, 16 or 32 for some transformers).
        normalization: ``"minus_one_one"`` (RAFT/WAFT, default), ``"zero_one"``, ``"zero_255"``, ``"imagenet"``, or a
            callable mapping (B, 3, H, W) in [0, 1] to the model input.
        output: optional callable picking the (B, 2, H, W) flow from the model output.
        device: where to run the model (default: the model's device).
        call_kwargs: extra keyword arguments of each call (e.g. ``{"iters": 12}``).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        *,
        stride: int = 8,
        normalization: str | Callable[[torch.Tensor], torch.Tensor] = "minus_one_one",
        output: Callable[[Any], torch.Tensor] | None = None,
        device: torch.device | str | None = None,
        call_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if not isinstance(model, torch.nn.Module):
            raise ConfigError(
                f"TorchFlowTeacher: expected an nn.Module, got {type(model).__name__}; to load a "
                "checkpoint use TorchFlowTeacher.from_checkpoint(path, model_factory)."
            )
        if stride < 1:
            raise ConfigError(f"TorchFlowTeacher: expected stride >= 1, got {stride}.")
        if isinstance(normalization, str) and normalization not in _NORMALISATIONS:
            raise ConfigError(
                f"TorchFlowTeacher: unknown normalization {normalization!r}; expected one of "
                f"{sorted(_NORMALISATIONS)} or a callable."
            )
        try:
            model.eval()
        except NotImplementedError:  # modules of torch.export programs are fixed in inference form already
            pass
        self.model = model.requires_grad_(False)
        if device is not None:
            self.model.to(device)
        self.stride = int(stride)
        self.normalization = normalization
        self.output = output or _select_flow
        self.call_kwargs = dict(call_kwargs or {})

    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike[str],
        model_factory: Callable[[], torch.nn.Module] | None = None,
        *,
        state_dict_key: str | None = None,
        strict: bool = True,
        **kwargs: Any,
    ) -> TorchFlowTeacher:
        """Loads weights from a local file.

        Args:
            path: a state-dict checkpoint (``.pth``/``.pt``, loaded with ``weights_only=True``; ``module.`` prefixes of
                DataParallel checkpoints are stripped) or, without ``model_factory``, a ``torch.export`` program
                (``.pt2``) whose forward takes the two normalised, padded images.
            model_factory: builds the untrained architecture the state dict belongs to.
            state_dict_key: key of the state dict inside the checkpoint (e.g. ``"model"``), if nested.
            strict: passed to ``load_state_dict``.
            **kwargs: forwarded to the constructor (stride, normalization, ...).
        """
        file = Path(path)
        if not file.is_file():
            raise MissingWeightsError(
                f"TorchFlowTeacher.from_checkpoint: no checkpoint at {str(file)!r}. v2g never "
                "downloads weights: pass the path of a local RAFT/WAFT-style checkpoint.",
                expected="an existing file",
                actual=str(file),
            )
        if model_factory is None:
            if file.suffix != ".pt2":
                raise ConfigError(
                    f"TorchFlowTeacher.from_checkpoint: {str(file)!r} is not a torch.export program "
                    "(.pt2); pass model_factory= to load a state dict into your architecture."
                )
            return cls(torch.export.load(str(file)).module(), **kwargs)
        state = torch.load(str(file), map_location="cpu", weights_only=True)
        if state_dict_key is not None:
            if state_dict_key not in state:
                raise ConfigError(
                    f"TorchFlowTeacher.from_checkpoint: key {state_dict_key!r} not in the checkpoint; "
                    f"it has {sorted(state)[:10]}."
                )
            state = state[state_dict_key]
        state = {k.removeprefix("module."): v for k, v in state.items()}
        model = model_factory()
        model.load_state_dict(state, strict=strict)
        return cls(model, **kwargs)

    def _normalize(self, images: torch.Tensor) -> torch.Tensor:
        if callable(self.normalization):
            return self.normalization(images)
        mean, std = _NORMALISATIONS[self.normalization]
        mean_t = torch.as_tensor(mean, dtype=images.dtype, device=images.device).reshape(-1, 1, 1)
        std_t = torch.as_tensor(std, dtype=images.dtype, device=images.device).reshape(-1, 1, 1)
        return (images - mean_t) / std_t

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor:
        check_pair("TorchFlowTeacher", images_a, images_b, names=("images_a", "images_b"))
        height, width = images_a.shape[-2:]
        pad_h = (-height) % self.stride
        pad_w = (-width) % self.stride
        pads = (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2)
        param = next(iter(self.model.parameters()), None)
        device = param.device if param is not None else images_a.device
        with torch.inference_mode():
            inputs = []
            for images in (images_a, images_b):
                x = self._normalize(images.detach().float().to(device))
                inputs.append(F.pad(x, pads, mode="replicate") if any(pads) else x)
            flow = self.output(self.model(inputs[0], inputs[1], **self.call_kwargs))
        expected = (images_a.shape[0], 2, height + pad_h, width + pad_w)
        if tuple(flow.shape) != expected:
            raise ShapeError(
                f"TorchFlowTeacher: the model returned flow of shape {tuple(flow.shape)}, expected "
                f"{expected} (full resolution, channels first). Pick the upsampled flow with output=.",
                expected=expected,
                actual=tuple(flow.shape),
            )
        flow = flow[:, :, pads[2] : pads[2] + height, pads[0] : pads[0] + width]
        return flow.float().clone().to(images_a.device)
