"""DDP: two gloo processes on the CPU. Ranks draw different pairs, resume from rank 0's checkpoint is reproducible
per rank, and ``step()`` issues no collective (a rank that skips steps cannot deadlock the others)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

COLLECTIVES = (
    "all_reduce",
    "all_gather",
    "all_gather_object",
    "broadcast",
    "broadcast_object_list",
    "barrier",
    "reduce",
    "gather",
    "scatter",
    "all_to_all",
    "reduce_scatter",
    "send",
    "recv",
    "isend",
    "irecv",
)


def _worker(rank: int, world: int, folder: str) -> None:
    import v2g
    from tests.core.conftest import ExactTeacher, indexed_frames, look_cameras

    dist.init_process_group("gloo", init_method=f"file://{folder}/rendezvous", rank=rank, world_size=world)
    try:
        cams = look_cameras(6, dtype=torch.float32)

        def make():
            reg = v2g.V2GRegularizer(v2g.V2GConfig(reference_width=None), teacher=ExactTeacher(cams, 3.0))
            reg.add_clip(indexed_frames(6), cams, clip_id="round0/clip0")
            return reg

        reg = make()
        assert (reg.rank, reg.world_size) == (rank, world)  # found from torch.distributed
        called = []
        saved = {name: getattr(dist, name) for name in COLLECTIVES}
        for name in COLLECTIVES:  # any collective inside step() is recorded
            setattr(dist, name, lambda *a, _n=name, **k: called.append(_n))
        depth = lambda c, g: torch.full((1, 1, 12, 16), 2.2, requires_grad=g)
        first = [reg.step(render_depth=depth, base_loss=1.0).info["pair"] for _ in range(3)]
        if rank == 0:
            torch.save(reg.state_dict(), f"{folder}/rank0.pt")
        after = [reg.step(render_depth=depth, base_loss=1.0).info["pair"] for _ in range(5)]
        for _ in range(3 if rank == 0 else 0):  # rank 1 skips these steps: nobody waits for it
            reg.step(render_depth=depth, base_loss=1.0)
        for name, fn in saved.items():
            setattr(dist, name, fn)
        dist.barrier()
        resumed = v2g.V2GRegularizer(v2g.V2GConfig(reference_width=None), teacher=ExactTeacher(cams, 3.0))
        resumed.load_state_dict(torch.load(f"{folder}/rank0.pt", weights_only=True))
        resumed.add_clip(indexed_frames(6), cams, clip_id="round0/clip0")  # the host re-adds its clips
        again = [resumed.step(render_depth=depth, base_loss=1.0).info["pair"] for _ in range(5)]
        pairs = sorted({(i, j) for _, i, j in reg._candidates})
        Path(folder, f"rank{rank}.json").write_text(
            json.dumps({"first": first, "after": after, "again": again, "called": called, "pairs": pairs})
        )
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_two_gloo_ranks(tmp_path):
    if not dist.is_available() or not dist.is_gloo_available():
        pytest.skip("torch.distributed with gloo is not available in this torch build")
    mp.spawn(_worker, args=(2, str(tmp_path)), nprocs=2, join=True)
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]
    assert all(r["called"] == [] for r in ranks)  # no collective inside step()
    shard0, shard1 = ({tuple(p) for p in r["pairs"]} for r in ranks)
    assert shard0 and shard1 and not shard0 & shard1  # a partition: the teacher of each pair is computed once
    assert len(shard0 | shard1) == 2 * (5 + 4)
    for r, shard in zip(ranks, (shard0, shard1)):
        assert {(i, j) for _, i, j in r["first"] + r["after"]} <= shard  # each rank draws among its own pairs
        assert (
            r["again"] == r["after"]
        )  # resumed from rank 0's checkpoint: this rank's draws continue exactly
