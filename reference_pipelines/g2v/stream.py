"""Streaming the sharded G2V dataset to many ranks and loader workers, each sample once per epoch.

The epoch's sample sequence does not depend on how many processes read it:

1. The shards are permuted (keyed by seed and epoch) and dealt round-robin to ``streams`` streams (a run
   constant, default 8); a stream is its shards' clips, each shard's clips permuted (keyed by seed, epoch and
   shard).
2. Epoch position p is clip ``p // streams`` of stream ``p % streams``; the epoch has ``L`` positions,
   ``streams x`` the shortest stream's length, floored to a multiple of ``global_batch x workers``.
3. Optimiser step s takes positions [s G, (s + 1) G), G = the global batch. Rank r's micro-batch k is
   positions ``(k W + r) B .. (k W + r) B + B - 1`` (W ranks, B clips per micro-batch). Micro-batch k is made
   by loader worker ``k mod workers`` (torch's DataLoader hands out worker batches round-robin).

So one process with B = 2 sees at step 0 exactly the clips that two processes with B = 1 see together, and
every clip of the first ``L`` positions is read exactly once per epoch by exactly one (rank, worker). When
``streams`` is a multiple of W x B, each rank reads only the shards of its own streams (ranks read disjoint
shards). Equal-sized shards and a clip count divisible by ``streams x G x workers`` use every clip; otherwise
the few clips past ``L`` wait for a later epoch, which deals the shards differently.

Resuming inside an epoch (:meth:`G2VShardStream.set_epoch` with ``start_batch``) rotates the worker roles so
that the new loader's first batch is the one the interrupted loader would have produced next.
"""

from __future__ import annotations

import tarfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import IterableDataset, get_worker_info

from v2g.errors import ConfigError

from .data import _EXTS, Manifest, _decode, read_manifest, shard_keys
from .randomness import keyed_generator

__all__ = ["G2VShardStream", "epoch_length", "epoch_streams", "rank_worker_positions"]


def epoch_streams(counts: list[int], *, streams: int, seed: int, epoch: int) -> list[list[tuple[int, int]]]:
    """Per stream, the epoch's (shard, position-in-shard) sequence.

    Args:
        counts: clips per shard.
        streams: the number of streams (a run constant; independent of ranks and workers).
        seed, epoch: the keys of the permutations.
    """
    if streams < 1:
        raise ConfigError(f"epoch_streams: streams must be >= 1, got {streams}.")
    order = torch.randperm(len(counts), generator=keyed_generator("shards", seed, epoch)).tolist()
    out: list[list[tuple[int, int]]] = [[] for _ in range(streams)]
    for j, shard in enumerate(order):
        perm = torch.randperm(counts[shard], generator=keyed_generator("clips", seed, epoch, shard)).tolist()
        out[j % streams].extend((shard, p) for p in perm)
    return out


def epoch_length(stream_lengths: list[int], unit: int) -> int:
    """Positions in the epoch: ``len(streams) x min length``, floored to a multiple of ``unit``."""
    total = len(stream_lengths) * min(stream_lengths)
    return (total // unit) * unit


def rank_worker_positions(
    length: int,
    *,
    world_size: int,
    rank: int,
    batch_size: int,
    num_workers: int,
    worker: int,
    start_batch: int = 0,
) -> list[int]:
    """Epoch positions a (rank, worker) reads, in the order it yields them.

    Args:
        length: positions in the epoch (a multiple of ``world_size x batch_size``).
        world_size, rank: the data-parallel layout.
        batch_size: clips per micro-batch.
        num_workers: loader workers of the rank (0 counts as 1: the main process).
        worker: this worker's id (physical, as torch reports it).
        start_batch: micro-batches of this epoch the rank has already consumed (resume).
    """
    nw = max(1, num_workers)
    per_rank = length // (world_size * batch_size)
    logical = (worker + start_batch) % nw
    out = []
    for k in range(start_batch, per_rank):
        if k % nw != logical:
            continue
        base = (k * world_size + rank) * batch_size
        out.extend(range(base, base + batch_size))
    return out


class G2VShardStream(IterableDataset):
    """The training loader's dataset: yields decoded clips of this rank, split among its workers.

    Args:
        root: the dataset folder (``index.json`` + ``shards/``).
        streams: streams of the epoch sequence (a run constant; see the module docstring).
        seed: keys the shard and clip permutations.
        world_size, rank: the data-parallel layout.
        batch_size: clips per micro-batch on this rank.
        accumulation: micro-batches per optimiser step.
        num_workers: the DataLoader's ``num_workers`` (the worker split needs it).
    """

    def __init__(
        self,
        root: str | Path,
        *,
        streams: int = 8,
        seed: int = 0,
        world_size: int = 1,
        rank: int = 0,
        batch_size: int = 1,
        accumulation: int = 1,
        num_workers: int = 0,
    ) -> None:
        super().__init__()
        if not 0 <= rank < world_size:
            raise ConfigError(f"G2VShardStream: rank {rank} outside [0, world_size={world_size}).")
        if min(streams, batch_size, accumulation) < 1 or num_workers < 0:
            raise ConfigError(
                f"G2VShardStream: streams, batch_size, accumulation must be >= 1 and num_workers >= 0, got "
                f"{streams}, {batch_size}, {accumulation}, {num_workers}."
            )
        self.manifest: Manifest = read_manifest(root)
        self.streams, self.seed = int(streams), int(seed)
        self.world_size, self.rank = int(world_size), int(rank)
        self.batch_size, self.accumulation, self.num_workers = (
            int(batch_size),
            int(accumulation),
            int(num_workers),
        )
        self.epoch, self.start_batch = 0, 0

    @property
    def global_batch(self) -> int:
        return self.world_size * self.batch_size * self.accumulation

    def _plan(self, epoch: int) -> tuple[list[list[tuple[int, int]]], int]:
        per_stream = epoch_streams(self.manifest.counts, streams=self.streams, seed=self.seed, epoch=epoch)
        unit = self.global_batch * max(1, self.num_workers)
        length = epoch_length([len(s) for s in per_stream], unit)
        if length == 0:
            raise ConfigError(
                f"G2VShardStream: {self.manifest.num_clips} clips in {len(self.manifest.counts)} shards cannot fill "
                f"one epoch of {unit} positions ({self.streams} streams, global batch {self.global_batch}, "
                f"{max(1, self.num_workers)} workers); use fewer --data-streams or workers, or more clips."
            )
        return per_stream, length

    def steps_per_epoch(self, epoch: int = 0) -> int:
        """Optimiser steps in an epoch."""
        return self._plan(epoch)[1] // self.global_batch

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        """Select the epoch and the micro-batches of it already consumed (call before iterating)."""
        self.epoch, self.start_batch = int(epoch), int(start_batch)

    def __len__(self) -> int:
        return (
            self._plan(self.epoch)[1] // (self.world_size * self.batch_size) - self.start_batch
        ) * self.batch_size

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        worker = 0 if info is None else info.id
        per_stream, length = self._plan(self.epoch)
        positions = rank_worker_positions(
            length,
            world_size=self.world_size,
            rank=self.rank,
            batch_size=self.batch_size,
            num_workers=self.num_workers,
            worker=worker,
            start_batch=self.start_batch,
        )
        # one open shard per stream: a stream walks its shards in order
        open_tars: dict[int, tuple[int, tarfile.TarFile, list[Any]]] = {}
        try:
            for p in positions:
                stream = p % self.streams
                shard, pos = per_stream[stream][p // self.streams]
                if stream not in open_tars or open_tars[stream][0] != shard:
                    if stream in open_tars:
                        open_tars[stream][1].close()
                    tar = tarfile.open(self.manifest.root / self.manifest.shards[shard]["file"], "r")  # noqa: SIM115
                    open_tars[stream] = (shard, tar, shard_keys(tar))
                _, tar, keys = open_tars[stream]
                _, members = keys[pos]
                yield _decode({e: tar.extractfile(members[e]).read() for e in _EXTS})  # type: ignore[union-attr]
        finally:
            for _, tar, _ in open_tars.values():
                tar.close()
