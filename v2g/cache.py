"""Compact CPU storage of teacher flows: fp16 flow plus a quantised confidence that also encodes the mask.

At 480 x 720 one directed pair costs 2 x 2 bytes (flow) + 1 byte (confidence code) per pixel = 1.73 MB, below the
2 MB budget; a clip's frames never have to stay on the accelerator.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["TeacherRecord", "encode_confidence", "weight_table"]

_LEVELS = 254  # code 0 = invalid, codes 1..255 = confidence 0..1


def encode_confidence(valid: torch.Tensor, confidence: torch.Tensor) -> torch.Tensor:
    """(…) bool mask and float confidence in [0, 1] -> uint8 codes (0 = invalid, else 1 + round(254 C))."""
    code = 1 + torch.round(confidence.clamp(0, 1) * _LEVELS)
    return torch.where(valid, code, torch.zeros_like(code)).to(torch.uint8)


def weight_table(gamma: float, *, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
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
        return cls(flow.detach().to("cpu", torch.float16).contiguous(),
                   encode_confidence(valid.cpu(), confidence.detach().cpu()).contiguous())

    def weights_and_target(self, grid: torch.Tensor, lut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The fast path's inputs: (1, 1, H, W) ``M^T C^gamma`` and (1, 2, H, W) landing points ``p + F^T``.

        Args:
            grid: (1, 2, H, W) pixel centres (:func:`v2g.pixel_grid`) on the target device and dtype.
            lut: (256,) weight per confidence code (:func:`weight_table`), same device and dtype.
        """
        code = self.code.to(grid.device, non_blocking=True)
        weight = lut[code.long()].unsqueeze(0)
        target = self.flow.to(grid.device, non_blocking=True).to(grid.dtype).unsqueeze(0) + grid
        return weight, target

    @property
    def nbytes(self) -> int:
        return self.flow.numel() * self.flow.element_size() + self.code.numel()
