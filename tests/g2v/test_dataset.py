"""The dataset builder turns raw rendered/real clip pairs into the training format, readable by the loader."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.g2v.build_dataset import build_clip, build_dataset
from v2g.reference_pipelines.g2v.data import CLIP_KEYS, G2VClipDataset, collate_clips
from v2g.reference_pipelines.g2v.tiny import tiny_pipeline

from v2g.errors import ShapeError


def _raw(spec, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    T, H, W = spec.frames, spec.height, spec.width
    K = torch.tensor([[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]]).expand(T, 3, 3).clone()
    return {
        "rendered": torch.rand(T, 3, H, W, generator=g),
        "real": torch.rand(T, 3, H, W, generator=g),
        "depths": 1 + torch.rand(T, 1, H, W, generator=g),
        "alphas": torch.ones(T, 1, H, W),
        "K": K,
        "w2c": torch.eye(4).expand(T, 4, 4).clone(),
        "caption": "a desk",
        "scene": "s0",
        "n_views": 3,
    }


def test_build_and_read(spec, tmp_path) -> None:
    from v2g.reference_pipelines.g2v.qf_codec import decode_cond, encode_cond

    pipe = tiny_pipeline(spec, with_depth=False)
    for i in range(2):
        torch.save(_raw(spec, i), tmp_path / f"s0_3v_c{i}.pt")
    build_dataset(pipe, sorted(tmp_path.glob("*.pt")), tmp_path / "data", clips_per_shard=1)
    ds = G2VClipDataset(tmp_path / "data")
    assert len(ds) == 2 and ds.ref_grid == (4, 6) and ds.frames == spec.frames
    assert ds.manifest.counts == [1, 1] and min((tmp_path / "data" / "shards").iterdir()).suffix == ".tar"
    assert ds.manifest.null_prompt.shape == (
        spec.text_len,
        spec.text_dim,
    )  # the empty prompt, for text dropout
    b = collate_clips([ds[1], ds[0]])
    assert set(b) == set(CLIP_KEYS) | {"index"} and b["index"].tolist() == [1, 0]
    assert b["target_latents"].shape == (2, spec.latent_frames, spec.latent_channels, *spec.latent_hw)
    assert b["cond"].shape == (2, spec.frames, 4, spec.height, spec.width) and b["valid"].dtype == torch.bool
    assert not torch.equal(b["control_latents"], b["target_latents"])
    assert ds[1]["meta"]["caption"] == "a desk" and ds[1]["meta"]["n_views"] == 3
    assert torch.equal(
        decode_cond(encode_cond(b["cond"][0])), b["cond"][0]
    )  # Q^F went through the uint8 codec


def test_build_errors(spec) -> None:
    pipe = tiny_pipeline(spec, with_depth=False)
    raw = _raw(spec, 0)
    raw.pop("K")
    with pytest.raises(ShapeError, match="lacks 'K'"):
        build_clip(pipe, raw)
    raw = _raw(spec, 0)
    raw["real"] = raw["real"][:5]
    with pytest.raises(ShapeError, match="differ"):
        build_clip(pipe, raw)


def test_clip_windows() -> None:
    from v2g.reference_pipelines.g2v.build_dataset import clip_windows

    from v2g.errors import ConfigError

    w = clip_windows(300, 49, 2)
    assert (
        [len(x) for x in w] == [49, 49]
        and w[0][1] - w[0][0] == 3
        and max(w[0]) < min(w[1])
        and max(w[1]) < 300
    )
    assert clip_windows(98, 49, 2) == [list(range(49)), list(range(49, 98))]
    with pytest.raises(ConfigError, match="cannot hold 2 non-overlapping clips"):
        clip_windows(97, 49, 2)


def test_raw_clips_from_reconstruction(spec) -> None:
    """With a stand-in trainer (a render function) and scene (cameras + images) of the pipeline's
    interfaces."""
    from types import SimpleNamespace

    from v2g.reference_pipelines.g2v.build_dataset import raw_clips_from_reconstruction

    N, H, W = 20, 16, 24
    imgs = torch.rand(N, 3, H, W)
    scene = SimpleNamespace(
        K=torch.eye(3).expand(N, 3, 3),
        w2c=torch.eye(4).expand(N, 4, 4),
        height=H,
        width=W,
        image=lambda i: imgs[i],
    )
    calls = []

    def render(K, w2c, width, height):
        calls.append((K.shape[0], width, height))
        c = K.shape[0]
        return SimpleNamespace(
            rgb=torch.full((c, 3, height, width), 2.0),
            depth=torch.ones(c, 1, height, width),
            alpha=torch.ones(c, 1, height, width),
        )

    clips = raw_clips_from_reconstruction(
        SimpleNamespace(render=render), scene, n_views=3, num_frames=9, num_clips=2
    )
    assert len(clips) == 2 and clips[1]["frame_indices"] == list(range(10, 19))
    assert clips[0]["rendered"].shape == (9, 3, H, W) and clips[0]["rendered"].max() == 1.0  # clamped
    torch.testing.assert_close(clips[1]["real"], imgs[10:19])
    assert clips[0]["n_views"] == 3 and sum(c[0] for c in calls) == 18 and calls[0][1:] == (W, H)
