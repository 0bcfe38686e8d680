"""Counter-based randomness for G2V training: every random draw is a pure function of its keys.

The diffusion timestep, the noise and the text-dropout coin of a clip at an optimiser step depend only on
(seed, step, the clip's global index), never on which rank, worker or micro-batch slot holds the clip. Hence a
run on two processes draws exactly what a run on one process draws at the same global batch, and resuming from
a checkpoint needs no generator state: the step and the data position determine every draw. The shard order of
an epoch is keyed the same way (:mod:`.stream`).
"""

from __future__ import annotations

import hashlib

import torch
from torch import Tensor

__all__ = ["derive_seed", "keyed_generator", "sample_diffusion_draws"]


def derive_seed(*keys: object) -> int:
    """A 63-bit seed from any printable keys (stable across processes, platforms and Python versions)."""
    digest = hashlib.blake2b(repr(tuple(keys)).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & ((1 << 63) - 1)


def keyed_generator(*keys: object) -> torch.Generator:
    """A CPU generator seeded with :func:`derive_seed` of ``keys``."""
    return torch.Generator().manual_seed(derive_seed(*keys))


def sample_diffusion_draws(
    seed: int, step: int, clip_indices: Tensor, latent_shape: tuple[int, ...], num_train_timesteps: int
) -> tuple[Tensor, Tensor, Tensor]:
    """The per-clip draws of one optimiser step.

    Args:
        seed: the run's seed.
        step: the global optimiser step.
        clip_indices: (B,) global clip indices of the micro-batch.
        latent_shape: (F, C, h, w) of one clip's latent.
        num_train_timesteps: the scheduler's training timesteps (1000).

    Returns:
        ``t`` (B,) int64 in [0, num_train_timesteps), ``noise`` (B, F, C, h, w) float32 standard normal and
        ``u`` (B,) float32 uniform in [0, 1) (the text-dropout coin).
    """
    ts, noise, coins = [], [], []
    for i in clip_indices.tolist():
        g = keyed_generator("diffusion", seed, step, int(i))
        ts.append(torch.randint(0, num_train_timesteps, (1,), generator=g))
        noise.append(torch.randn(latent_shape, generator=g))
        coins.append(torch.rand(1, generator=g))
    return torch.cat(ts), torch.stack(noise), torch.cat(coins)
