"""Robust statistics of an SfM point cloud: far outliers that must not seed Gaussians.

A few points triangulated from near-parallel rays (or a corrupted model) can lie hundreds of scene radii away.
Seeded as Gaussians they stay in the model, cover pixels with a tiny opacity at a huge depth, and dominate
every expected-depth render behind them, so a handful can multiply a run's depth error many times over.
:func:`far_points` flags them with a scale-free rule that keeps the long, legitimate tail of an
unbounded scene's background: a point is far when its distance to the cloud's coordinate-wise median exceeds
``factor`` times the median of those distances (the default 25 keeps backgrounds up to 25 times farther
than the typical point; a breakdown point of 50 %, so even many outliers cannot move the reference).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from v2g.errors import ConfigError

__all__ = ["FAR_FACTOR", "FarPoints", "far_points"]

FAR_FACTOR = 25.0


@dataclass(frozen=True)
class FarPoints:
    """The result of :func:`far_points`.

    Attributes:
        mask: (P,) bool, True for a far point.
        median_distance: the median distance to the cloud's median point (scene units).
        max_distance: the largest distance (scene units).
        factor: the rule's factor.
    """

    mask: Tensor
    median_distance: float
    max_distance: float
    factor: float

    @property
    def count(self) -> int:
        return int(self.mask.sum())

    def describe(self) -> str:
        """One sentence with the counts, for warnings."""
        return (
            f"{self.count} of {self.mask.numel()} SfM points lie farther than {self.factor:g} x the median "
            f"distance ({self.median_distance:.4g}) from the cloud's median point (up to {self.max_distance:.4g})"
        )


def far_points(points: Tensor, *, factor: float = FAR_FACTOR) -> FarPoints:
    """Flag far outliers of ``points`` (P, 3) (see the module docstring).

    Raises:
        ConfigError: ``factor`` is not a finite number > 1.
    """
    if not (float(factor) > 1 and float(factor) < float("inf")):
        raise ConfigError(
            f"far_points: expected a finite factor > 1, got {factor}.", expected="> 1", actual=factor
        )
    P = int(points.shape[0])
    if P == 0:
        return FarPoints(torch.zeros(0, dtype=torch.bool), 0.0, 0.0, float(factor))
    x = points.detach().double().cpu()
    d = (x - x.median(dim=0).values).norm(dim=1)
    med = float(d.median())
    mask = d > factor * med if med > 0 else torch.zeros(P, dtype=torch.bool)
    return FarPoints(mask, med, float(d.max()), float(factor))
