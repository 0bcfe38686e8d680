"""The sharded dataset streamed to ranks and loader workers: each clip once per epoch, world-size-invariant order,
faithful mid-epoch resume, and the compact Q^F codec."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import DataLoader
from v2g.reference_pipelines.g2v.data import G2VClipDataset, collate_clips
from v2g.reference_pipelines.g2v.qf_codec import decode_cond, encode_cond, quantization_step
from v2g.reference_pipelines.g2v.stream import G2VShardStream, rank_worker_positions
from v2g.reference_pipelines.g2v.train import make_tiny_dataset

from v2g.errors import ConfigError, ShapeError


@pytest.fixture(scope="module")
def data16(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp("d16"), n_clips=16, clips_per_shard=2).parent  # 8 shards


def _read(root, *, rank, world, workers, batch=1, acc=1, epoch=0, start=0, streams=4):
    s = G2VShardStream(
        root,
        streams=streams,
        seed=3,
        world_size=world,
        rank=rank,
        batch_size=batch,
        accumulation=acc,
        num_workers=workers,
    )
    s.set_epoch(epoch, start)
    dl = DataLoader(s, batch_size=batch, num_workers=workers, collate_fn=collate_clips)
    return [b["index"].tolist() for b in dl]


def test_two_ranks_two_workers_see_each_clip_once_per_epoch(data16) -> None:
    orders = []
    for epoch in (0, 1):
        per_rank = [_read(data16, rank=r, world=2, workers=2, epoch=epoch) for r in (0, 1)]
        flat = [i for r in per_rank for b in r for i in b]
        assert sorted(flat) == list(range(16))  # every clip, exactly once
        assert len(per_rank[0]) == len(per_rank[1]) == 8  # equal batch counts keep DDP in step
        shards = [{i // 2 for b in r for i in b} for r in per_rank]
        assert not shards[0] & shards[1]  # the ranks read disjoint shards
        orders.append(per_rank)
        # one process with the same global batch of 2 sees, step by step, the clips both ranks see together
        single = _read(data16, rank=0, world=1, workers=0, batch=2, epoch=epoch)
        assert [sorted(b) for b in single] == [sorted(a + b) for a, b in zip(*per_rank)]
    assert orders[0] != orders[1]  # each epoch deals the shards anew


def test_uneven_dataset_no_duplicates_equal_counts(tmp_path) -> None:
    root = make_tiny_dataset(tmp_path, n_clips=9, clips_per_shard=2).parent  # 5 shards, the last one short
    per_rank = [_read(root, rank=r, world=2, workers=2, streams=2) for r in (0, 1)]
    flat = [i for r in per_rank for b in r for i in b]
    steps = G2VShardStream(root, streams=2, seed=3, world_size=2, num_workers=2).steps_per_epoch()
    # 2 streams x the shorter stream (3 or 4 clips, as the shards fall), floored to global batch x workers
    assert (
        len(flat) == len(set(flat)) == 2 * steps and steps in (2, 4) and len(per_rank[0]) == len(per_rank[1])
    )


def test_mid_epoch_resume_continues_the_same_sequence(data16) -> None:
    full = _read(data16, rank=1, world=2, workers=2)
    for start in (1, 2, 3):
        assert _read(data16, rank=1, world=2, workers=2, start=start) == full[start:]
    assert rank_worker_positions(8, world_size=2, rank=0, batch_size=1, num_workers=2, worker=1) == [2, 6]


def test_stream_errors(data16) -> None:
    with pytest.raises(ConfigError, match="rank 2 outside"):
        G2VShardStream(data16, world_size=2, rank=2)
    s = G2VShardStream(data16, streams=16, world_size=2, batch_size=1, accumulation=4, num_workers=2)
    with pytest.raises(ConfigError, match="cannot fill one epoch"):
        s.steps_per_epoch()


def test_random_access_matches_the_stream(data16) -> None:
    ds = G2VClipDataset(data16)
    assert len(ds) == 16 and ds.ref_grid == (4, 6)
    b = next(iter(DataLoader(G2VShardStream(data16, streams=4), batch_size=1, collate_fn=collate_clips)))
    i = int(b["index"][0])
    torch.testing.assert_close(ds[i]["target_latents"], b["target_latents"][0], rtol=0, atol=0)


def test_qf_codec_error_bound_and_zero_flow() -> None:
    g = torch.Generator().manual_seed(0)
    cond = torch.cat(
        [torch.rand(5, 2, 16, 24, generator=g), torch.rand(5, 2, 16, 24, generator=g) * 2 - 1], 1
    )
    cond[-1, 2:] = 0  # the last frame's flow is zero by construction
    back = decode_cond(encode_cond(cond))
    for c in range(4):
        assert (back[:, c] - cond[:, c]).abs().max() <= quantization_step(c) / 2 + 1e-7
    assert torch.equal(back[-1, 2:], torch.zeros_like(back[-1, 2:]))
    assert torch.equal(decode_cond(encode_cond(back)), back)  # the grid is a fixed point
    smooth = torch.linspace(0, 1, 49 * 4 * 60 * 90).reshape(49, 4, 60, 90)
    assert len(encode_cond(smooth)) < 0.1 * smooth.numel()  # uint8 codes, then deflate on smooth maps
    with pytest.raises(ShapeError, match="NaN or infinite"):
        encode_cond(torch.full((1, 4, 2, 2), float("nan")))
    with pytest.raises(ShapeError, match="expected 4 channels"):
        encode_cond(torch.zeros(1, 3, 2, 2))
