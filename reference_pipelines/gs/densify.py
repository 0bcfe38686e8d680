"""Adaptive density control of 3DGS: clone, split, prune, opacity reset (Kerbl et al. 2023).

gsplat ships these rules as ``DefaultStrategy``, but only in the optional CUDA extra; this module implements the same
rules on top of any :class:`~.render.protocol.Renderer`'s statistics, so the CPU and GPU paths densify alike.

The rules (``cfg`` = :class:`~.config.DensifyConfig`, ``E`` = scene extent):

1. **Statistics**, every step: for each camera c in which Gaussian i is visible (``radii[c, i] > 0``), add the norm of
   its screen-space position gradient, converted from pixels to NDC units (``dL/dx_ndc = dL/dx_px * W / 2``, the same
   for y with H), to ``grad2d[i]`` and 1 to ``count[i]``. Each camera's photometric loss is a mean over its pixels
   (3DGS with batch size 1, one real and one pseudo view per step), so unlike gsplat's batched trainer the gradient is
   not multiplied by the number of cameras.
2. **Growth**, at steps ``start < step < stop`` with ``step % every == 0``: Gaussians whose mean gradient
   ``grad2d / count`` exceeds ``grad_threshold`` grow. Those with ``max(scale) <= clone_scale * E`` are *cloned*
   (an exact copy is appended; the next gradient step separates them); the larger ones are *split*: replaced by two
   children drawn from the parent's own Gaussian (``mu + R diag(s) z``, ``z ~ N(0, I)``), with scales ``s /
   split_factor`` and the parent's rotation, opacity and colour. Clones made in this step are not split. Growth stops
   at ``max_gaussians`` (the highest mean gradients win; a CPU-budget bound that 3DGS does not have).
3. **Pruning**, right after growth: Gaussians with opacity below ``prune_opacity``, and, once the first opacity reset
   has happened (``step > reset_every``), those with ``max(scale) > prune_scale * E`` (with
   ``prune_scale_by_distance`` and the training cameras' centres: ``prune_scale * max(E, d)``, d the distance to the
   nearest centre, so a far Gaussian may be as large as its distance allows). (3DGS's screen-size rule is
   off, as in gsplat's default: graphdeco's implementation never applies it.) The statistics are then zeroed.
4. **Opacity reset**, at steps ``0 < step < stop`` with ``step % reset_every == 0``: opacities are clamped to at most
   ``2 * prune_opacity`` and their Adam moments zeroed (graphdeco counts steps from 1, so there is no reset at the
   start; gsplat's ``step % reset_every == 0`` also fires at step 0).

Adam moments follow their parameters: a pruned Gaussian's rows are dropped, a new Gaussian (clone or split child)
starts with zero moments, a surviving one keeps its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from v2g.errors import ShapeError

from ..config import DensifyConfig
from .gaussians import PARAM_NAMES, GaussianModel

__all__ = [
    "DensifyState",
    "accumulate",
    "density_control",
    "duplicate",
    "quat_to_rotmat",
    "remove",
    "reset_opacity",
    "split",
]


@dataclass
class DensifyState:
    """Running screen-space statistics, one row per Gaussian.

    Attributes:
        grad2d: (N,) sum over visible (step, camera) of the NDC-space position-gradient norm.
        count: (N,) number of visible (step, camera) pairs.
    """

    grad2d: Tensor
    count: Tensor

    @classmethod
    def zeros(cls, n: int, device: torch.device | str = "cpu") -> DensifyState:
        """Empty statistics for ``n`` Gaussians."""
        return cls(torch.zeros(n, device=device), torch.zeros(n, device=device))

    def state_dict(self) -> dict[str, Tensor]:
        """Tensors for a checkpoint."""
        return {"grad2d": self.grad2d, "count": self.count}

    @classmethod
    def from_state_dict(cls, sd: dict[str, Tensor]) -> DensifyState:
        """Inverse of :meth:`state_dict`."""
        return cls(sd["grad2d"].clone(), sd["count"].clone())


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """(N, 4) quaternions w, x, y, z (normalised here) to (N, 3, 3) rotation matrices."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)


def accumulate(state: DensifyState, means2d_grad: Tensor, radii: Tensor, width: int, height: int) -> None:
    """Add one step's screen-space statistics (rule 1 of the module docstring) in place.

    Args:
        state: the running statistics, N rows.
        means2d_grad: (C, N, 2) gradient of the loss with respect to the projected centres, per pixel.
        radii: (C, N) screen radii; > 0 where the Gaussian is visible.
        width: image width W in pixels.
        height: image height H in pixels.

    Raises:
        ShapeError: the shapes do not agree with each other or with ``state``.
    """
    n = state.grad2d.shape[0]
    if (
        means2d_grad.ndim != 3
        or means2d_grad.shape[1:] != (n, 2)
        or tuple(radii.shape) != tuple(means2d_grad.shape[:2])
    ):
        raise ShapeError(
            f"accumulate: expected means2d_grad (C, {n}, 2) and radii (C, {n}), got {tuple(means2d_grad.shape)} and "
            f"{tuple(radii.shape)}.",
            expected=f"(C, {n}, 2), (C, {n})",
            actual=(tuple(means2d_grad.shape), tuple(radii.shape)),
        )
    scale = means2d_grad.new_tensor([width / 2.0, height / 2.0])
    norms = (means2d_grad.detach() * scale).norm(dim=-1)  # (C, N)
    visible = (radii > 0).to(norms.dtype)
    state.grad2d += (norms * visible).sum(dim=0).to(state.grad2d.dtype)
    state.count += visible.sum(dim=0).to(state.count.dtype)


def _rebuild(
    model: GaussianModel,
    optimizer: torch.optim.Optimizer,
    make_param: Callable[[str, Tensor], Tensor],
    make_moment: Callable[[Tensor], Tensor],
) -> None:
    """Replace every parameter by ``make_param(name, old)`` and every per-Gaussian Adam moment by ``make_moment``."""
    for name in PARAM_NAMES:
        old = model.params[name]
        new = nn.Parameter(make_param(name, old.detach()))
        for group in optimizer.param_groups:
            if any(p is old for p in group["params"]):
                group["params"] = [new]
        state = optimizer.state.pop(old, None)
        if state:
            optimizer.state[new] = {
                k: (make_moment(v) if torch.is_tensor(v) and v.ndim > 0 and v.shape[0] == old.shape[0] else v)
                for k, v in state.items()
            }
        model.params[name] = new


@torch.no_grad()
def duplicate(
    model: GaussianModel, optimizer: torch.optim.Optimizer, state: DensifyState, mask: Tensor
) -> None:
    """Append an exact copy of each Gaussian in ``mask`` ((N,) bool); copies get zero Adam moments."""
    sel = mask.nonzero().squeeze(-1)
    _rebuild(
        model,
        optimizer,
        lambda _, p: torch.cat([p, p[sel]]),
        lambda v: torch.cat([v, torch.zeros_like(v[sel])]),
    )
    state.grad2d = torch.cat([state.grad2d, state.grad2d[sel]])
    state.count = torch.cat([state.count, state.count[sel]])


@torch.no_grad()
def split(
    model: GaussianModel,
    optimizer: torch.optim.Optimizer,
    state: DensifyState,
    mask: Tensor,
    *,
    factor: float = 1.6,
    generator: torch.Generator | None = None,
) -> None:
    """Replace each Gaussian in ``mask`` by two children sampled from it (rule 2); children go at the end.

    Args:
        model: the Gaussians (modified in place).
        optimizer: its Adam (moments of survivors kept, children's zero).
        state: densification statistics (children inherit the parent's rows).
        mask: (N,) bool, the Gaussians to split.
        factor: children's scales are the parent's divided by this.
        generator: the RNG for the children's offsets (on the CPU; seeded by the caller for reproducibility).
    """
    sel = mask.nonzero().squeeze(-1)
    rest = (~mask).nonzero().squeeze(-1)
    p = model.params
    scales = torch.exp(p["scales"][sel])  # (S, 3)
    rot = quat_to_rotmat(p["quats"][sel])  # (S, 3, 3)
    z = torch.randn(2, len(sel), 3, generator=generator).to(scales)
    offsets = torch.einsum("sij,bsj->bsi", rot, z * scales)  # (2, S, 3)
    children = {
        "means": (p["means"][sel] + offsets).reshape(-1, 3),
        "scales": torch.log(scales / factor).repeat(2, 1),
    }

    def make_param(name: str, old: Tensor) -> Tensor:
        new = children.get(name)
        if new is None:
            new = old[sel].repeat(2, *([1] * (old.ndim - 1)))
        return torch.cat([old[rest], new])

    _rebuild(
        model,
        optimizer,
        make_param,
        lambda v: torch.cat([v[rest], v.new_zeros((2 * len(sel), *v.shape[1:]))]),
    )
    state.grad2d = torch.cat([state.grad2d[rest], state.grad2d[sel].repeat(2)])
    state.count = torch.cat([state.count[rest], state.count[sel].repeat(2)])


@torch.no_grad()
def remove(model: GaussianModel, optimizer: torch.optim.Optimizer, state: DensifyState, mask: Tensor) -> None:
    """Delete the Gaussians in ``mask`` ((N,) bool) with their Adam moments and statistics."""
    keep = (~mask).nonzero().squeeze(-1)
    _rebuild(model, optimizer, lambda _, p: p[keep], lambda v: v[keep])
    state.grad2d = state.grad2d[keep]
    state.count = state.count[keep]


@torch.no_grad()
def reset_opacity(model: GaussianModel, optimizer: torch.optim.Optimizer, value: float) -> None:
    """Clamp every opacity to at most ``value`` (rule 4) and zero the opacity group's Adam moments."""
    logit = math.log(value / (1.0 - value))
    old = model.params["opacities"]
    old.data.clamp_(max=logit)
    state = optimizer.state.get(old)
    if state:
        for k, v in state.items():
            if k != "step" and torch.is_tensor(v):
                v.zero_()


def size_allowance(means: Tensor, scene_extent: float, camera_centres: Tensor | None) -> Tensor:
    """(N,) the length the pruning size rule scales: ``max(E, distance to the nearest camera centre)``, or E for
    every Gaussian without centres. ``means`` (N, 3) and ``camera_centres`` (C, 3) in the same frame."""
    extent = means.new_full((means.shape[0],), float(scene_extent))
    if camera_centres is None or camera_centres.numel() == 0 or means.shape[0] == 0:
        return extent
    nearest = torch.cdist(means.detach().float(), camera_centres.to(means.device).float()).min(dim=1).values
    return torch.maximum(extent, nearest.to(extent.dtype))


def density_control(
    model: GaussianModel,
    optimizer: torch.optim.Optimizer,
    state: DensifyState,
    step: int,
    cfg: DensifyConfig,
    scene_extent: float,
    generator: torch.Generator | None = None,
    camera_centres: Tensor | None = None,
) -> dict[str, int]:
    """Run rules 2 to 4 of the module docstring at ``step``.

    ``camera_centres`` (C, 3), the training cameras' centres in the model's frame, turns on the distance-aware size
    rule of pruning when ``cfg.prune_scale_by_distance`` (None: 3DGS's rule).

    The trainer calls it after ``optimizer.step()`` (so that no step is lost: a replaced parameter has no gradient)
    and after :func:`accumulate` has added this step's statistics.

    Returns:
        Counts ``{"cloned", "split", "pruned", "reset"}`` (all 0 when nothing ran at this step).
    """
    out = {"cloned": 0, "split": 0, "pruned": 0, "reset": 0}
    if step >= cfg.stop:
        return out
    if step > cfg.start and step % cfg.every == 0:
        with torch.no_grad():
            mean_grad = state.grad2d / state.count.clamp_min(1.0)
            grow = mean_grad > cfg.grad_threshold
            budget = max(0, cfg.max_gaussians - len(model))
            if int(grow.sum()) > budget:  # keep the `budget` highest gradients among the candidates
                top = torch.topk(
                    torch.where(grow, mean_grad, torch.full_like(mean_grad, -1.0)), budget
                ).indices
                grow = torch.zeros_like(grow)
                grow[top] = True
            small = model.scales.max(dim=-1).values <= cfg.clone_scale * scene_extent
            is_clone = grow & small
            is_split = grow & ~small
            out["cloned"] = int(is_clone.sum())
            out["split"] = int(is_split.sum())
        if out["cloned"]:
            duplicate(model, optimizer, state, is_clone)
        if out["split"]:
            is_split = torch.cat([is_split, is_split.new_zeros(out["cloned"])])
            split(model, optimizer, state, is_split, factor=cfg.split_factor, generator=generator)
        with torch.no_grad():
            prune = model.opacities < cfg.prune_opacity
            if cfg.reset_every > 0 and step > cfg.reset_every:
                prune |= model.scales.max(dim=-1).values > cfg.prune_scale * size_allowance(
                    model.means, scene_extent, camera_centres if cfg.prune_scale_by_distance else None
                )
            out["pruned"] = int(prune.sum())
        if out["pruned"]:
            remove(model, optimizer, state, prune)
        state.grad2d.zero_()
        state.count.zero_()
    if cfg.reset_every > 0 and step > 0 and step % cfg.reset_every == 0:
        reset_opacity(model, optimizer, 2.0 * cfg.prune_opacity)
        out["reset"] = 1
    return out
