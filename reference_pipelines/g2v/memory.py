"""The memory plan of G2V training: what is frozen, what trains, and the bytes each part holds per rank.

Counts come from the model's parameter names and shapes only, so the plan of the real CogVideoX-5B-I2V is
computed on the meta device without weights (tests/g2v/test_meta_scale.py). Activations are not planned here:
gradient checkpointing (on by default, ``G2VTrainConfig.gradient_checkpointing``) keeps one block's activations
plus the block inputs; their size needs a GPU measurement (``benchmarks/bench_g2v_blocks.py``).

Data parallel (DDP): every rank holds the frozen weights (bf16), the trainable FP32 master weights, their FP32
gradients and AdamW's two FP32 moments. DeepSpeed ZeRO-2: the engine keeps the module in bf16 (2 bytes for
every parameter) and partitions the FP32 master weights, the gradients and the moments over the ranks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from v2g.errors import ConfigError

__all__ = ["MemoryPlan", "memory_plan"]


@dataclass(frozen=True)
class MemoryPlan:
    """Parameter counts and bytes per rank of one training stage."""

    stage: int
    world_size: int
    zero_stage: int
    frozen_params: int
    trainable_params: int
    groups: dict[str, int]
    frozen_bytes: int
    trainable_bytes: int
    gradient_bytes: int
    optimizer_bytes: int

    @property
    def total_bytes(self) -> int:
        return self.frozen_bytes + self.trainable_bytes + self.gradient_bytes + self.optimizer_bytes

    def as_dict(self) -> dict[str, Any]:
        return asdict(self) | {"total_bytes": self.total_bytes}


def memory_plan(
    model: nn.Module,
    stage: int,
    *,
    train_ref_attention: bool = False,
    frozen_dtype: torch.dtype = torch.bfloat16,
    world_size: int = 1,
    zero_stage: int = 0,
) -> MemoryPlan:
    """The plan of ``model`` (a :class:`G2VModel`, possibly on the meta device) at ``stage``.

    Args:
        stage: 1 or 2.
        train_ref_attention: as the trainer's flag.
        frozen_dtype: dtype of the frozen weights (bf16 under mixed precision).
        world_size: data-parallel ranks.
        zero_stage: 0 (DDP) or 2 (DeepSpeed ZeRO-2).

    Raises:
        ConfigError: an unknown stage or ZeRO stage.
    """
    if stage not in (1, 2) or zero_stage not in (0, 2) or world_size < 1:
        raise ConfigError(
            f"memory_plan: stage must be 1 or 2, zero_stage 0 or 2 and world_size >= 1; got {stage}, {zero_stage}, "
            f"{world_size}."
        )
    groups: dict[str, int] = {"gate": 0, "cond": 0, "backbone": 0, "frozen": 0}
    for name, p in model.named_parameters():
        groups[model.parameter_group_of(name, stage, train_ref_attention)] += p.numel()
    frozen = groups.pop("frozen")
    trainable = sum(groups.values())
    fb = torch.empty((), dtype=frozen_dtype).element_size()
    if zero_stage == 0:
        trainable_bytes, grad_bytes, opt_bytes = 4 * trainable, 4 * trainable, 8 * trainable
    else:  # bf16 module copy + partitioned FP32 master, gradients and moments
        trainable_bytes = 2 * trainable + 4 * trainable // world_size
        grad_bytes, opt_bytes = 4 * trainable // world_size, 8 * trainable // world_size
    return MemoryPlan(
        stage,
        world_size,
        zero_stage,
        frozen,
        trainable,
        groups,
        fb * frozen,
        trainable_bytes,
        grad_bytes,
        opt_bytes,
    )
