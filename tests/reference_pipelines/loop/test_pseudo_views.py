"""The pseudo-view store: frames, cameras and cached depth by (clip_id, t), its draws, checkpoints and the layout
of older checkpoints."""

from __future__ import annotations

import io

import pytest
import torch
from v2g.reference_pipelines.loop.pseudo_views import PseudoViews, legacy_state_dict

import v2g
from v2g.errors import ConfigError, ShapeError

from ..helpers import assert_same_state, legacy_pseudo_layout

H, W = 6, 8


def _cameras(n: int, shift: float = 0.0) -> v2g.Cameras:
    K = torch.tensor([[10.0, 0.0, W / 2], [0.0, 10.0, H / 2], [0.0, 0.0, 1.0]]).expand(n, 3, 3).clone()
    w2c = torch.eye(4).repeat(n, 1, 1)
    w2c[:, 0, 3] = torch.arange(n, dtype=torch.float32) * 0.1 + shift
    return v2g.Cameras(K, w2c, H, W)


def _store(depths: bool = True) -> PseudoViews:
    """Two clips of 3 and 2 frames whose pixels encode (clip, t); depths 10 * clip + t + 1."""
    store = PseudoViews()
    for c, n in enumerate((3, 2)):
        frames = torch.stack([torch.full((3, H, W), (10 * c + t) / 100) for t in range(n)])
        d = torch.stack([torch.full((1, H, W), 10.0 * c + t + 1) for t in range(n)]) if depths else None
        store.add_clip(f"r0c{c}", frames, _cameras(n, shift=float(c)), depths=d)
    return store


def test_views_are_numbered_clip_by_clip() -> None:
    store = _store()
    assert len(store) == 5 and store.clip_ids == ["r0c0", "r0c1"]
    assert [(store.view(i).clip_id, store.view(i).t) for i in range(5)] == [
        ("r0c0", 0),
        ("r0c0", 1),
        ("r0c0", 2),
        ("r0c1", 0),
        ("r0c1", 1),
    ]
    v = store.view(4)
    assert (
        v.index == 4 and v.frame.shape == (1, 3, H, W) and v.K.shape == (1, 3, 3) and v.w2c.shape == (1, 4, 4)
    )
    assert torch.equal(v.frame, store.frames("r0c1")[1:2])
    assert torch.equal(v.w2c, store.cameras("r0c1").w2c[1:2]) and float(v.w2c[0, 0, 3]) == pytest.approx(1.1)
    assert len(PseudoViews()) == 0 and PseudoViews().clip_ids == []


def test_sample_is_one_randint_draw_over_all_views() -> None:
    """The loop's draw: the same generator state gives the same view as ``torch.randint(len, (1,))``."""
    store = _store()
    g, ref = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    for _ in range(20):
        assert store.sample(g).index == int(torch.randint(len(store), (1,), generator=ref))
    assert torch.equal(g.get_state(), ref.get_state())


def test_cached_depth_is_the_given_render_until_refreshed() -> None:
    store = _store()
    assert store.num_cached_depths == 5
    given = store.cached_depth("r0c1", 1)
    assert given.shape == (1, 1, H, W) and float(given.max()) == 12.0
    fresh = torch.full((1, 1, H, W), 7.0, requires_grad=True)
    store.refresh_depth("r0c1", 1, fresh * 2)
    got = store.cached_depth("r0c1", 1)
    assert float(got.max()) == 14.0 and not got.requires_grad  # detached
    assert float(store.cached_depth("r0c1", 0).max()) == 11.0 and store.num_cached_depths == 5
    # a store without depths caches from the first refresh on
    bare = _store(depths=False)
    assert bare.num_cached_depths == 0
    with pytest.raises(
        ConfigError, match="frame 0 of clip 'r0c0' has no cached depth; add the clip with depths="
    ):
        bare.cached_depth("r0c0", 0)
    bare.refresh_depth("r0c0", 0, torch.ones(1, 1, H, W))
    assert bare.num_cached_depths == 1


def test_depths_are_stored_as_views_of_the_render() -> None:
    store = PseudoViews()
    depths = torch.rand(2, 1, H, W)
    store.add_clip("c", torch.rand(2, 3, H, W), _cameras(2), depths=depths)
    assert store.cached_depth("c", 1).data_ptr() == depths[1:2].data_ptr()


def test_errors() -> None:
    store = _store()
    with pytest.raises(ConfigError, match="clip 'r0c0' is already in the store"):
        store.add_clip("r0c0", torch.rand(3, 3, H, W), _cameras(3))
    with pytest.raises(
        ShapeError, match=r"PseudoViews.add_clip: expected frames of shape \(B, 3, H, W\).*permute"
    ):
        store.add_clip("x", torch.rand(3, H, W, 3), _cameras(3))
    with pytest.raises(ShapeError, match="expected frames with batch 3 and size"):
        store.add_clip("x", torch.rand(2, 3, H, W), _cameras(3))
    with pytest.raises(ShapeError, match=r"expected depths of shape \(2, 1, 6, 8\) like frames"):
        store.add_clip("x", torch.rand(2, 3, H, W), _cameras(2), depths=torch.rand(3, 1, H, W))
    with pytest.raises(ShapeError, match=r"PseudoViews.refresh_depth: expected depth with batch 1 and size"):
        store.refresh_depth("r0c0", 0, torch.rand(1, 1, H, W + 1))
    with pytest.raises(ConfigError, match="clip 'r0c1' has 2 frames, no frame 2"):
        store.refresh_depth("r0c1", 2, torch.rand(1, 1, H, W))
    with pytest.raises(ConfigError, match=r"no clip 'r9c9' in the store \(it holds \['r0c0', 'r0c1'\]\)"):
        store.frames("r9c9")
    with pytest.raises(IndexError, match="index 5 out of range for 5 views"):
        store.view(5)
    with pytest.raises(ConfigError, match="the store is empty"):
        PseudoViews().sample(torch.Generator())
    assert len(store) == 5  # the failed additions left nothing behind


def test_state_dict_round_trip() -> None:
    store = _store()
    store.refresh_depth("r0c0", 2, torch.full((1, 1, H, W), 5.0))
    buf = io.BytesIO()
    torch.save(store.state_dict(), buf)
    loaded = PseudoViews()
    loaded.load_state_dict(torch.load(io.BytesIO(buf.getvalue()), weights_only=False), depth_device="cpu")
    assert_same_state(loaded.state_dict(), store.state_dict())
    assert [loaded.view(i).index for i in range(len(loaded))] == list(range(5))
    g = torch.Generator().manual_seed(1)
    assert loaded.sample(g).clip_id == store.sample(torch.Generator().manual_seed(1)).clip_id
    empty = PseudoViews()
    empty.load_state_dict(PseudoViews().state_dict())
    assert len(empty) == 0


def test_load_state_dict_names_the_conversion_of_the_old_layout() -> None:
    buffer, _ = legacy_pseudo_layout(_store())
    with pytest.raises(
        ConfigError, match=r"got version None; the flat pseudo-view buffer .* legacy_state_dict"
    ):
        PseudoViews().load_state_dict(buffer)  # type: ignore[arg-type]


def test_legacy_layout_converts_to_the_same_store() -> None:
    store = _store()
    store.refresh_depth("r0c1", 0, torch.full((1, 1, H, W), 3.0))
    buffer, depths = legacy_pseudo_layout(store)
    assert buffer is not None and len(depths) == 5
    loaded = PseudoViews()
    loaded.load_state_dict(legacy_state_dict(buffer, depths))
    assert_same_state(loaded.state_dict(), store.state_dict())
    # before the first round the old layout held no buffer
    assert legacy_state_dict(None, {}) == PseudoViews().state_dict()


def test_legacy_layout_errors() -> None:
    buffer, depths = legacy_pseudo_layout(_store())
    assert buffer is not None
    shuffled = {**buffer, "frame_index": [0, 2, 1, 0, 1]}
    with pytest.raises(ConfigError, match="clip 'r0c0' is not stored as contiguous frames"):
        legacy_state_dict(shuffled, depths)
    with pytest.raises(
        ConfigError, match="the old depth cache has 'r5c0/1' but the buffer has no clip 'r5c0'"
    ):
        legacy_state_dict(buffer, {"r5c0/1": torch.ones(1, 1, H, W)})
