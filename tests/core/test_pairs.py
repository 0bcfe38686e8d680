"""Which pairs V2G draws: degenerate motion, DDP shards and per-rank seeds."""

from __future__ import annotations

import math

import pytest
import torch

import v2g
from tests.core.conftest import ExactTeacher, indexed_frames, look_cameras
from v2g.pairs import drawable_pairs, relative_motion, shard_owner, step_seed


def _rotation(angle: float, axis: int = 1) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    a, b = [k for k in range(3) if k != axis]
    rot = torch.eye(3, dtype=torch.float64)
    rot[a, a], rot[a, b], rot[b, a], rot[b, b] = c, -s, s, c
    return rot


def _poses(rotations: list[torch.Tensor], centres: list[list[float]], dtype=torch.float32) -> v2g.Cameras:
    c2w = torch.eye(4, dtype=torch.float64).repeat(len(rotations), 1, 1)
    for k, (rot, centre) in enumerate(zip(rotations, centres)):
        c2w[k, :3, :3], c2w[k, :3, 3] = rot, torch.tensor(centre, dtype=torch.float64)
    K = (
        torch.tensor([[14.0, 0, 8], [0, 14.0, 6], [0, 0, 1]], dtype=dtype)
        .expand(len(rotations), 3, 3)
        .clone()
    )
    return v2g.Cameras.from_c2w(K, c2w.to(dtype), 12, 16)


def test_duplicated_non_identity_float32_poses_have_zero_angle():
    rot = _rotation(0.1) @ _rotation(0.0, axis=0)
    cams = _poses([rot, rot], [[0.3, -0.2, 1.0], [0.3, -0.2, 1.0]])
    w2c = cams.w2c.clone()
    w2c[1] = torch.linalg.inv(cams.c2w[1])  # the same pose inverted another way: float32 rounding differs
    cams = v2g.Cameras(cams.K, w2c, 12, 16)
    rel = cams.to(dtype=torch.float64)
    trace = float((rel.w2c[1, :3, :3] @ rel.c2w[0, :3, :3]).trace())
    assert math.acos(min(1.0, (trace - 1) / 2)) > 1e-4  # the trace's floor, above the 1e-6 rad threshold
    distance, angle = relative_motion(cams, [0], [1])
    assert float(distance) < 1e-6 and float(angle) < 1e-7
    pairs, zero, rotation = drawable_pairs(cams, (1,), 1e-6)
    assert pairs == [] and (zero, rotation) == (1, 0)


@pytest.mark.parametrize("angle", [1e-4, 0.01, 1.0, 3.0])
def test_rotation_angle_is_accurate_at_every_size(angle):
    cams = _poses(
        [torch.eye(3, dtype=torch.float64), _rotation(angle, axis=2)],
        [[0, 0, 0], [0, 0, 0]],
        dtype=torch.float64,
    )
    assert float(relative_motion(cams, [0], [1])[1]) == pytest.approx(angle, rel=1e-9)


def test_rotation_only_pairs_are_not_drawn_and_never_count():
    rots = [_rotation(0.05 * k) for k in range(4)]
    centres = [[0, 0, 0], [0, 0, 0], [0.2, 0, 0], [0.4, 0, 0]]  # frames 0 and 1 only rotate
    cams = _poses(rots, centres)
    pairs, zero, rotation = drawable_pairs(cams, (1, 2), 1e-6)
    assert (0, 1) not in pairs and (zero, rotation) == (0, 1) and len(pairs) == 4
    reg = v2g.V2GRegularizer(v2g.V2GConfig(reference_width=None), teacher=ExactTeacher(cams, 3.0))
    reg.add_clip(indexed_frames(4), cams, clip_id="r")
    assert reg.clip_stats("r")["rotation_only_pairs"] == 1
    drawn = {(p.src, p.dst) for p in reg.sample_pairs(200)}
    assert not drawn & {(0, 1), (1, 0)}


def test_shards_partition_every_clip_and_agree_across_ranks():
    cams = look_cameras(6, dtype=torch.float32)
    shards = []
    for rank in range(3):
        reg = v2g.V2GRegularizer(
            v2g.V2GConfig(reference_width=None), teacher=ExactTeacher(cams, 3.0), rank=rank, world_size=3
        )
        reg.add_clip(indexed_frames(6), cams, clip_id="round0/clip1")
        shards.append({(i, j) for _, i, j in reg._candidates})
    everything = v2g.V2GRegularizer(v2g.V2GConfig(reference_width=None), teacher=ExactTeacher(cams, 3.0))
    everything.add_clip(indexed_frames(6), cams, clip_id="round0/clip1")
    assert set().union(*shards) == {(i, j) for _, i, j in everything._candidates}
    assert sum(len(s) for s in shards) == everything.num_pairs  # disjoint
    assert all(len(s) >= 2 for s in shards) and all(
        (j, i) in s for s in shards for i, j in s
    )  # both directions
    assert {shard_owner("a", k, 4) for k in range(8)} == {0, 1, 2, 3}


def test_step_seeds_differ_per_rank_and_step():
    seeds = {step_seed(0, r, s) for r in range(4) for s in range(100)}
    assert len(seeds) == 400 and all(0 <= x < 2**63 for x in seeds)
    assert step_seed(3, 1, 7) == step_seed(3, 1, 7)


def test_bad_rank_is_refused():
    with pytest.raises(v2g.ConfigError, match="rank"):
        v2g.V2GRegularizer(rank=2, world_size=2)
