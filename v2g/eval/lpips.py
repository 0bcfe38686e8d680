"""LPIPS (Zhang et al. 2018) from local weight files, with AlexNet / VGG16 feature stacks in plain torch.

v2g never downloads weights and cannot use torchvision here, so the two backbones are defined below with the
exact layer layout of ``torchvision.models.alexnet().features`` and ``torchvision.models.vgg16().features``
(same module indices, so a torchvision state dict loads as is). The user supplies two files:

- **backbone**: a torchvision-style state dict of the ImageNet classifier, e.g. ``alexnet-owt-7be5be79.pth``
  or ``vgg16-397923af.pth`` (keys ``features.<i>.weight`` / ``features.<i>.bias``; ``classifier.*`` keys are
  ignored). Keys without the ``features.`` prefix (a saved ``features`` module) are accepted too.
  ``.pth``/``.pt`` files are read with ``torch.load(weights_only=True)``; ``.safetensors`` files need the
  ``safetensors`` package.
- **linear heads**: the ``lpips`` package's ``weights/v0.1/alex.pth`` or ``vgg.pth`` (keys
  ``lin<k>.model.1.weight`` of shape ``(1, C_k, 1, 1)``; ``lin<k>.model.0.weight`` and ``lin<k>.weight`` are
  accepted as well).

Convention:
    images ``(B, 3, H, W)`` float in [0, 1]; they are mapped to [-1, 1] and normalised with LPIPS's fixed
    shift/scale before the backbone. The output is ``(B,)``, 0 for identical images, larger = more different.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Literal, cast

import torch
from torch import nn

from v2g._checks import check_pair
from v2g.errors import ConfigError, MissingDependencyError, MissingWeightsError

__all__ = [
    "LPIPS",
    "LPIPS_CHANNELS",
    "AlexNetFeatures",
    "VGG16Features",
    "load_lpips",
    "load_state_dict_file",
]

NetName = Literal["alex", "vgg"]

#: Channels of the five tapped feature layers per backbone.
LPIPS_CHANNELS: dict[str, tuple[int, ...]] = {
    "alex": (64, 192, 384, 256, 256),
    "vgg": (64, 128, 256, 512, 512),
}

# Cumulative end index (exclusive) in ``features`` of each tapped ReLU: AlexNet relu1..relu5, VGG16
# relu1_2..relu5_3.
_TAPS: dict[str, tuple[int, ...]] = {"alex": (2, 5, 8, 10, 12), "vgg": (4, 9, 16, 23, 30)}
# LPIPS's ScalingLayer constants (inputs in [-1, 1]).
_SHIFT = (-0.030, -0.088, -0.188)
_SCALE = (0.458, 0.448, 0.450)


class AlexNetFeatures(nn.Sequential):
    """``torchvision.models.alexnet().features``: 13 modules, indices 0-12, no weights by itself."""

    def __init__(self) -> None:
        super().__init__(
            nn.Conv2d(3, 64, kernel_size=11, stride=4, padding=2),
            nn.ReLU(),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.Conv2d(64, 192, kernel_size=5, padding=2),
            nn.ReLU(),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.Conv2d(192, 384, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(384, 256, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(256, 256, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(kernel_size=3, stride=2),
        )


class VGG16Features(nn.Sequential):
    """``torchvision.models.vgg16().features`` (configuration "D", no batch norm): modules 0-30."""

    def __init__(self) -> None:
        layers: list[nn.Module] = []
        c_in = 3
        for v in (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"):
            if v == "M":
                layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            else:
                layers += [nn.Conv2d(c_in, int(v), kernel_size=3, padding=1), nn.ReLU()]
                c_in = int(v)
        super().__init__(*layers)


def load_state_dict_file(path: str | os.PathLike[str], what: str) -> dict[str, torch.Tensor]:
    """Read a state dict from a local file (never downloads).

    Args:
        path: a ``.pth``/``.pt``/``.bin`` file (read with ``torch.load(weights_only=True)``) or
            ``.safetensors``.
        what: what the file is, for error messages (e.g. ``"LPIPS backbone"``).

    Returns:
        ``{key: tensor}``; a checkpoint of the form ``{"state_dict": {...}}`` is unwrapped.

    Raises:
        MissingWeightsError: the file does not exist.
        MissingDependencyError: a ``.safetensors`` file without the ``safetensors`` package.
        ConfigError: the file does not hold a mapping of tensors.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise MissingWeightsError(f"{what} weights not found at {path!r}: pass the path of a local file")
    if path.endswith(".safetensors"):
        try:
            from safetensors.torch import load_file
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise MissingDependencyError(
                f"reading {path!r} needs the safetensors package: pip install safetensors"
            ) from exc
        sd: object = load_file(path)
    else:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(sd, Mapping) and "state_dict" in sd and isinstance(sd["state_dict"], Mapping):
        sd = sd["state_dict"]
    if not isinstance(sd, Mapping) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise ConfigError(f"{what} file {path!r} does not hold a state dict (a mapping of names to tensors)")
    return dict(sd)


def _backbone_state(sd: Mapping[str, torch.Tensor], net: str, path: str) -> dict[str, torch.Tensor]:
    feats = {k[len("features.") :]: v for k, v in sd.items() if k.startswith("features.")}
    if not feats:
        feats = {k: v for k, v in sd.items() if k.split(".")[0].isdigit()}
    if not feats:
        raise ConfigError(
            f"LPIPS backbone file {path!r} has no 'features.<i>.weight' keys (got e.g. {sorted(sd)[:4]}); "
            f"expected a torchvision-style {net} state dict"
        )
    return feats


def _linear_state(sd: Mapping[str, torch.Tensor], n_layers: int, path: str) -> list[torch.Tensor]:
    weights = []
    for k in range(n_layers):
        for key in (f"lin{k}.model.1.weight", f"lin{k}.model.0.weight", f"lin{k}.weight"):
            if key in sd:
                weights.append(sd[key])
                break
        else:
            raise ConfigError(
                f"LPIPS linear-head file {path!r} lacks lin{k}.model.1.weight (got keys {sorted(sd)}); "
                "expected the lpips package's weights/v0.1/<net>.pth"
            )
    return weights


class LPIPS(nn.Module):
    """LPIPS distance with a frozen backbone and linear heads (eval mode, no dropout).

    Build it with :func:`load_lpips`; the constructor makes an uninitialised network (for tests that fill it
    with random weights).

    Args:
        net: ``"alex"`` (the common choice for reporting) or ``"vgg"``.
    """

    shift: torch.Tensor
    scale: torch.Tensor

    def __init__(self, net: NetName = "alex") -> None:
        super().__init__()
        if net not in _TAPS:
            raise ConfigError(
                f"net must be 'alex' or 'vgg', got {net!r}", expected=("alex", "vgg"), actual=net
            )
        self.net = net
        self.features = AlexNetFeatures() if net == "alex" else VGG16Features()
        self.lins = nn.ModuleList(nn.Conv2d(c, 1, kernel_size=1, bias=False) for c in LPIPS_CHANNELS[net])
        self.register_buffer("shift", torch.tensor(_SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(_SCALE).view(1, 3, 1, 1), persistent=False)
        self.requires_grad_(False)
        self.eval()

    def _taps(self, x: torch.Tensor) -> list[torch.Tensor]:
        out, start = [], 0
        for end in _TAPS[self.net]:
            for i in range(start, end):
                x = self.features[i](x)
            out.append(x)
            start = end
        return out

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """LPIPS distance per image.

        Args:
            pred: ``(B, 3, H, W)`` in [0, 1].
            target: ``(B, 3, H, W)`` in [0, 1].

        Returns:
            ``(B,)`` distances (``>= 0``; 0 when ``pred == target``).

        Raises:
            ShapeError: the inputs differ in shape or are not ``(B, 3, H, W)``.
        """
        check_pair("LPIPS", pred, target)
        dtype = self.shift.dtype
        fa = self._taps(((pred.to(dtype) * 2 - 1) - self.shift) / self.scale)
        fb = self._taps(((target.to(dtype) * 2 - 1) - self.shift) / self.scale)
        total = torch.zeros(pred.shape[0], dtype=dtype, device=pred.device)
        for a, b, lin in zip(fa, fb, self.lins, strict=True):
            # Unit-normalise along channels (LPIPS's eps 1e-10), square the difference, weight, average over
            # space.
            a = a / (a.square().sum(dim=1, keepdim=True).sqrt() + 1e-10)
            b = b / (b.square().sum(dim=1, keepdim=True).sqrt() + 1e-10)
            total = total + lin((a - b).square()).mean(dim=(1, 2, 3))
        return total


def load_lpips(
    backbone_path: str | os.PathLike[str] | None,
    linear_path: str | os.PathLike[str] | None,
    net: NetName = "alex",
    device: torch.device | str = "cpu",
) -> LPIPS:
    """Build :class:`LPIPS` from local files (see the module docstring for the accepted formats).

    Args:
        backbone_path: torchvision-style state dict of AlexNet or VGG16 (``features.*`` keys).
        linear_path: the ``lpips`` package's linear-head file for the same ``net``.
        net: ``"alex"`` or ``"vgg"``.
        device: where the model lives.

    Returns:
        The model in eval mode, gradients off.

    Raises:
        MissingWeightsError: a path is ``None`` or the file does not exist.
        ConfigError: a file does not match the chosen ``net`` (wrong keys or shapes).
    """
    if backbone_path is None or linear_path is None:
        missing = [
            name for name, p in (("backbone_path", backbone_path), ("linear_path", linear_path)) if p is None
        ]
        raise MissingWeightsError(
            f"LPIPS needs local weight files, missing: {', '.join(missing)}. Give a torchvision {net} state "
            f"dict (e.g. alexnet-owt-7be5be79.pth) and the lpips package's weights/v0.1/{net}.pth; v2g never "
            "downloads them"
        )
    model = LPIPS(net)
    bb = _backbone_state(load_state_dict_file(backbone_path, "LPIPS backbone"), net, os.fspath(backbone_path))
    try:
        model.features.load_state_dict(bb, strict=True)
    except RuntimeError as exc:
        raise ConfigError(
            f"LPIPS backbone file {os.fspath(backbone_path)!r} does not match torchvision's {net} features: "
            f"{exc}"
        ) from exc
    lin = _linear_state(
        load_state_dict_file(linear_path, "LPIPS linear head"), len(model.lins), os.fspath(linear_path)
    )
    for k, w in enumerate(lin):
        weight = cast(torch.Tensor, model.lins[k].weight)
        if tuple(w.shape) != tuple(weight.shape):
            raise ConfigError(
                f"LPIPS linear head lin{k} in {os.fspath(linear_path)!r} has shape {tuple(w.shape)}, "
                f"expected {tuple(weight.shape)} for net={net!r} (alex and vgg heads are not interchangeable)"
            )
        weight.copy_(w)
    return model.to(device)


def load_lpips_or_reason(
    backbone_path: str | os.PathLike[str] | None,
    linear_path: str | os.PathLike[str] | None,
    net: NetName = "alex",
    device: torch.device | str = "cpu",
) -> tuple[LPIPS | None, str | None]:
    """:func:`load_lpips`, or ``(None, reason)`` when weights are missing (for reports that mark LPIPS n/a).

    Only missing weights (no path, no file) become a reason; a file that exists but does not match still
    raises, since that is a user error to fix, not an unavailable metric.

    Args:
        backbone_path: as :func:`load_lpips`, may be ``None``.
        linear_path: as :func:`load_lpips`, may be ``None``.
        net: ``"alex"`` or ``"vgg"``.
        device: where the model lives.

    Returns:
        ``(model, None)`` or ``(None, message of the MissingWeightsError)``; pass both to
        :func:`~v2g.eval.rendering_metrics`.

    Raises:
        ConfigError: a given file does not match the chosen ``net``.
    """
    try:
        return load_lpips(backbone_path, linear_path, net=net, device=device), None
    except MissingWeightsError as exc:
        return None, str(exc)
