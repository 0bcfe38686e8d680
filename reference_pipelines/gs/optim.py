"""The 3DGS optimiser set-up: one Adam with one parameter group per Gaussian attribute, position lr decay.

Learning rates are those of 3DGS (graphdeco and gsplat's ``simple_trainer``): the position lr is multiplied by the
scene extent (so it is in the scene's own units) and decays exponentially, ``lr(t) = lr0 (lr1 / lr0) ** (t / T)``,
from ``means_lr_init`` to ``means_lr_final`` over the run's ``T`` steps; the other groups keep constant rates. Adam's
epsilon is 1e-15, as in 3DGS. Each group holds exactly one parameter and carries its name in ``group["name"]``, so
density control (:mod:`.densify`) can replace a parameter and resize its Adam moments consistently.
"""

from __future__ import annotations

import math

import torch

from v2g.errors import ConfigError

from ..config import OptimConfig
from .gaussians import PARAM_NAMES, GaussianModel

__all__ = ["group_learning_rates", "make_optimizer", "means_lr", "set_means_lr"]


def group_learning_rates(cfg: OptimConfig, scene_extent: float) -> dict[str, float]:
    """The initial learning rate of each parameter group (position lr already scaled by ``scene_extent``)."""
    return {
        "means": cfg.means_lr_init * scene_extent,
        "scales": cfg.scales_lr,
        "quats": cfg.quats_lr,
        "opacities": cfg.opacities_lr,
        "sh0": cfg.sh0_lr,
        "shN": cfg.shN_lr,
    }


def make_optimizer(model: GaussianModel, cfg: OptimConfig, scene_extent: float) -> torch.optim.Adam:
    """An Adam over ``model``'s six parameters, one named group each.

    Raises:
        ConfigError: ``scene_extent`` is not positive.
    """
    if not (scene_extent > 0 and math.isfinite(scene_extent)):
        raise ConfigError(
            f"make_optimizer: expected a positive finite scene_extent, got {scene_extent}.",
            expected="> 0",
            actual=scene_extent,
        )
    lrs = group_learning_rates(cfg, scene_extent)
    groups = [{"params": [model.params[name]], "lr": lrs[name], "name": name} for name in PARAM_NAMES]
    return torch.optim.Adam(groups, eps=cfg.eps, betas=(0.9, 0.999))


def means_lr(step: int, cfg: OptimConfig, scene_extent: float, max_steps: int) -> float:
    """The position learning rate at ``step`` (exponential decay, clamped to the end value after ``max_steps``)."""
    t = min(max(step, 0), max(max_steps, 1)) / max(max_steps, 1)
    lr0 = cfg.means_lr_init * scene_extent
    lr1 = cfg.means_lr_final * scene_extent
    return float(math.exp((1.0 - t) * math.log(lr0) + t * math.log(lr1)))


def set_means_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set the learning rate of the ``"means"`` group."""
    for group in optimizer.param_groups:
        if group.get("name") == "means":
            group["lr"] = lr
