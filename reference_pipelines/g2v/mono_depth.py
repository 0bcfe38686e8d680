"""Monocular depth for the Flow-Geometry condition: a provider protocol and a transformers implementation.

The paper uses Depth Anything 3 (DA3MONO-LARGE), which ships outside transformers; any Depth-Anything-style
model that transformers' ``AutoModelForDepthEstimation`` loads (Depth Anything V1/V2, DPT) works here from a
local folder. A custom model plugs in through the :class:`MonoDepthProvider` protocol.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from v2g.errors import ShapeError

from ._deps import IMAGENET_MEAN, IMAGENET_STD, load_local_model

__all__ = ["MonoDepthProvider", "TransformersDepthProvider"]


@runtime_checkable
class MonoDepthProvider(Protocol):
    """``provider(images (B, 3, H, W) in [0, 1]) -> (B, 1, H, W)`` relative depth or disparity.

    Attributes:
        is_disparity: True when larger values are nearer (Depth Anything's relative output).
    """

    is_disparity: bool

    def __call__(self, images: Tensor) -> Tensor: ...


class TransformersDepthProvider(nn.Module):
    """A transformers depth-estimation model (e.g. Depth Anything V2) loaded from a local folder.

    Args:
        model: an ``AutoModelForDepthEstimation`` instance (for tests), or None to load ``path``.
        path: a local folder with ``config.json`` and weights; never downloads.
        input_size: the short side the image is resized to (a multiple of the patch size, 14; Depth Anything:
            518).
        is_disparity: whether the model predicts disparity (Depth Anything relative models: True).
        patch: the backbone patch size the input is rounded to.

    Raises:
        MissingWeightsError: ``path`` is not a folder with a ``config.json``.
    """

    def __init__(
        self,
        model: nn.Module | None = None,
        *,
        path: str | Path | None = None,
        input_size: int = 518,
        is_disparity: bool = True,
        patch: int = 14,
    ) -> None:
        super().__init__()
        if model is None:
            model = load_local_model(
                path,
                "AutoModelForDepthEstimation",
                what="TransformersDepthProvider",
                flag="--g2v-depth-model",
                example="Depth-Anything-V2",
            )
        self.model = model.eval().requires_grad_(False)
        self.input_size = int(input_size)
        self.is_disparity = bool(is_disparity)
        self.patch = int(patch)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @torch.no_grad()
    def forward(self, images: Tensor) -> Tensor:
        """Predict (B, 1, H, W) relative depth/disparity at the input size.

        Args:
            images: (B, 3, H, W) RGB in [0, 1].
        """
        if images.ndim != 4 or images.shape[1] != 3:
            raise ShapeError(
                f"TransformersDepthProvider: expected images of shape (B, 3, H, W), got {tuple(images.shape)}."
            )
        H, W = images.shape[-2:]
        s = self.input_size / min(H, W)
        h = max(self.patch, round(H * s / self.patch) * self.patch)
        w = max(self.patch, round(W * s / self.patch) * self.patch)
        x = F.interpolate(images, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        x = (x - self.mean.to(x)) / self.std.to(x)
        param = next(self.model.parameters())
        pred = self.model(pixel_values=x.to(param.dtype)).predicted_depth  # (B, h', w')
        pred = pred.unsqueeze(1) if pred.ndim == 3 else pred
        return F.interpolate(pred.to(images.dtype), size=(H, W), mode="bilinear", align_corners=False)
