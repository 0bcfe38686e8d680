"""The teacher cache's RAM budget and memory-mapped spill, and checkpoints that stay small."""

from __future__ import annotations

import io

import pytest
import torch

import v2g
from tests.core.conftest import ExactTeacher, indexed_frames, look_cameras

PER_CLIP = 2 * (4 + 3) * 12 * 16 * 5  # 5 frames: 14 directed pairs of 12 x 16 x 5 bytes


def _reg(cams, **kwargs) -> v2g.V2GRegularizer:
    return v2g.V2GRegularizer(v2g.V2GConfig(reference_width=None), teacher=ExactTeacher(cams, 3.0), **kwargs)


def _fill(reg, cams, clips: int = 3) -> None:
    for k in range(clips):
        reg.add_clip(indexed_frames(5), cams, clip_id=f"round0/clip{k}")


def _steps(reg, n: int = 6) -> list[tuple]:
    depth = lambda c, g: torch.full((1, 1, 12, 16), 2.2, requires_grad=g)
    outs = [reg.step(render_depth=depth, base_loss=1.0) for _ in range(n)]
    return [(o.info["pair"], o.info["raw_loss"], o.loss.item()) for o in outs]


def test_ram_stays_within_budget_and_spilled_clips_give_identical_steps(tmp_path):
    cams = look_cameras(5, dtype=torch.float32)
    budgeted = _reg(cams, cache_budget_bytes=PER_CLIP + 10, spill_dir=tmp_path)
    unbounded = _reg(cams, cache_budget_bytes=None)
    _fill(budgeted, cams)
    _fill(unbounded, cams)
    memory = budgeted.cache_memory()
    assert (
        memory["ram_bytes"] == PER_CLIP <= memory["budget_bytes"] and memory["spilled_bytes"] == 2 * PER_CLIP
    )
    assert [budgeted.clip_stats(f"round0/clip{k}")["spilled"] for k in range(3)] == [False, True, True]
    assert len(list(tmp_path.iterdir())) == 4  # flows and codes of two clips
    for key, record in unbounded._clips["round0/clip2"].records.items():
        spilled = budgeted._clips["round0/clip2"].records[key]
        assert torch.equal(record.flow, spilled.flow) and torch.equal(record.code, spilled.code)
    assert _steps(budgeted, 30) == _steps(unbounded, 30)
    budgeted.clear()
    assert list(tmp_path.iterdir()) == []


def test_spill_without_a_folder_warns_once_and_cleans_up():
    cams = look_cameras(5, dtype=torch.float32)
    reg = _reg(cams, cache_budget_bytes=0)
    with pytest.warns(ResourceWarning, match="spill_dir=") as record:
        _fill(reg, cams, 2)
    assert len(record) == 1
    folder = reg._cache._spill_dir
    assert folder is not None and len(list(folder.iterdir())) == 4
    del reg
    import gc

    gc.collect()
    assert not folder.exists()


def test_checkpoints_are_small_by_default_and_clips_are_re_added_on_resume():
    cams = look_cameras(5, dtype=torch.float32)
    reg = _reg(cams, checkpoint_cache_bytes=PER_CLIP)  # two clips exceed it
    _fill(reg, cams, 2)
    _steps(reg, 5)
    state = reg.state_dict()
    assert "clips" not in state and set(state["clip_pairs"]) == {"round0/clip0", "round0/clip1"}
    buffer = io.BytesIO()
    torch.save(state, buffer)
    assert buffer.tell() < 20_000  # the cache alone is 2 x 13 kB
    buffer.seek(0)
    resumed = _reg(cams)
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    assert resumed.pending_clips == ["round0/clip0", "round0/clip1"]
    with pytest.raises(v2g.ConfigError, match=r"re-add them with reg.add_clip"):
        resumed.step(render_depth=lambda c, g: torch.ones(1, 1, 12, 16))
    _fill(resumed, cams, 2)  # the host re-adds its clips (same frames, cameras, ids)
    assert resumed.pending_clips == [] and _steps(resumed) == _steps(reg)
    assert "clips" in reg.state_dict(include_cache=True) and "clips" in _reg(cams).state_dict()


def test_a_cuda_checkpoint_loads_on_a_cpu_machine():
    cams = look_cameras(5, dtype=torch.float32)
    reg = _reg(cams)
    _fill(reg, cams, 1)
    state = reg.state_dict(include_cache=True)
    for clip in state["clips"].values():
        clip["device"] = "cuda:3"  # as written on a GPU machine
    state["generator"] = state["generator"].clone()
    resumed = _reg(cams)
    resumed.load_state_dict(state)
    pair = resumed.sample_pair()
    expected = "cuda" if torch.cuda.device_count() > 3 else "cpu"
    assert pair.cameras_src.device.type == expected
    resumed.load_state_dict(state, map_location="cpu")
    assert resumed.sample_pair().cameras_src.device.type == "cpu"
    assert _steps(resumed, 1)[0][2] > 0
