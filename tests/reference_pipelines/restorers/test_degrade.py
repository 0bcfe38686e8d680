"""Simulated restoration artefacts: identity at level 0, determinism, and which families keep motion true."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.restorers.degrade import (
    FAMILIES,
    MOTION_PRESERVING,
    degrade,
    parse_families,
    value_noise,
)

from v2g.errors import ConfigError, ShapeError

H, W, F, DEPTH = 16, 24, 30.0, 2.0


def clip(shifts_px, seed=0, W=W):
    """A textured fronto-parallel plane at DEPTH seen by cameras shifted along x by integer pixels."""
    T = len(shifts_px)
    K = torch.tensor([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]], dtype=torch.float64).repeat(T, 1, 1)
    w2c = torch.eye(4, dtype=torch.float64).repeat(T, 1, 1)
    w2c[:, 0, 3] = -torch.tensor(shifts_px, dtype=torch.float64) * DEPTH / F
    tex = (
        torch.rand(3, H, W + 16, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) * 0.6
        + 0.2
    )
    frames = torch.stack(
        [tex[:, :, s : s + W] for s in shifts_px]
    )  # frame t pixel j shows plane column j + s_t
    return frames, torch.full((T, 1, H, W), DEPTH, dtype=torch.float64), (K, w2c)


@pytest.mark.parametrize("family", FAMILIES)
def test_level_zero_is_identity_and_each_family_acts_alone(family):
    frames, depths, cams = clip([0, 2, 5], W=128)  # blur scales with W / 256
    same = degrade(frames, 0.0, family, depths=depths, cameras=cams)
    torch.testing.assert_close(same, frames, atol=0, rtol=0)
    out = degrade(frames, 1.0, family, depths=depths, cameras=cams, clip_id="a", feature_size=0.3)
    assert out.shape == frames.shape and out.dtype == frames.dtype
    assert 0 <= float(out.min()) and float(out.max()) <= 1
    assert float((out - frames).abs().max()) > 1e-3, family
    again = degrade(frames, 1.0, family, depths=depths, cameras=cams, clip_id="a", feature_size=0.3)
    torch.testing.assert_close(again, out, atol=0, rtol=0)  # deterministic per (seed, clip_id)
    stronger = degrade(frames, 1.0, family, depths=depths, cameras=cams, clip_id="a", feature_size=0.3)
    weaker = degrade(frames, 0.3, family, depths=depths, cameras=cams, clip_id="a", feature_size=0.3)
    assert float((weaker - frames).abs().mean()) < float((stronger - frames).abs().mean())


@pytest.mark.parametrize("family", ["texture", "hallucination"])
def test_surface_attached_families_keep_the_known_flow(family):
    shifts = [0, 2, 5]
    frames, depths, cams = clip(shifts)
    out = degrade(frames, 1.0, family, depths=depths, cameras=cams, clip_id="a", feature_size=0.3)
    delta = out - frames
    # Frame t pixel j and frame 0 pixel j + s_t see the same surface point: the change there is identical.
    for t, s in enumerate(shifts[1:], 1):
        torch.testing.assert_close(delta[t, :, :, : W - s], delta[0, :, :, s:], atol=1e-9, rtol=0)


def test_static_camera_pair_gets_identical_changes():
    frames, depths, cams = clip([3, 3])
    out = degrade(
        frames,
        1.0,
        ("texture", "hallucination", "blur"),
        depths=depths,
        cameras=cams,
        clip_id="x",
        feature_size=0.3,
    )
    torch.testing.assert_close(out[0], out[1], atol=0, rtol=0)
    # Families whose motion is not true change a static pair differently.
    for family in ("swim", "pose_drift", "flicker"):
        moved = degrade(frames, 1.0, family, depths=depths, cameras=cams, clip_id="x")
        assert float((moved[0] - moved[1]).abs().max()) > 1e-3, family


def test_per_clip_and_shared_fields():
    frames, depths, cams = clip([0, 1])
    kw = {"depths": depths, "cameras": cams, "feature_size": 0.3}
    t_a = degrade(frames, 1.0, "texture", clip_id="a", **kw)
    t_b = degrade(frames, 1.0, "texture", clip_id="b", **kw)
    torch.testing.assert_close(t_a, t_b, atol=0, rtol=0)  # surface-attached change is the same in every clip
    h_a = degrade(frames, 1.0, "hallucination", clip_id="a", **kw)
    h_b = degrade(frames, 1.0, "hallucination", clip_id="b", **kw)
    assert float((h_a - h_b).abs().max()) > 1e-2  # hallucinated detail differs between clips
    t_seed = degrade(frames, 1.0, "texture", clip_id="a", seed=1, **kw)
    assert float((t_seed - t_a).abs().max()) > 1e-2


def test_pose_drift_starts_at_zero_and_grows():
    frames, _depths, cams = clip([0, 0, 0, 0])
    out = degrade(frames, 1.0, "pose_drift", cameras=cams, clip_id="c")
    torch.testing.assert_close(out[0], frames[0], atol=1e-6, rtol=0)
    d = [float((out[t] - frames[t]).abs().mean()) for t in range(4)]
    assert d[1] < d[2] < d[3]


def test_value_noise_is_continuous_and_bounded():
    table = torch.rand(4096, 2, dtype=torch.float64) * 2 - 1
    x = torch.rand(500, 3, dtype=torch.float64) * 10
    v, v_eps = value_noise(x, table), value_noise(x + 1e-6, table)
    assert float(v.abs().max()) <= 1 and float((v - v_eps).abs().max()) < 1e-4
    lattice = torch.tensor([[2.0, 3.0, 4.0]], dtype=torch.float64)
    assert float((value_noise(lattice, table) - value_noise(lattice + 1e-9, table)).abs().max()) < 1e-6


def test_parse_families_and_errors():
    assert parse_families("all") == FAMILIES and parse_families("motion") == MOTION_PRESERVING
    assert parse_families("blur, flicker,blur") == ("blur", "flicker")
    frames, depths, cams = clip([0, 1])
    with pytest.raises(ConfigError, match=r"unknown artefact families \['fog'\]"):
        degrade(frames, 1.0, "fog")
    with pytest.raises(ConfigError, match="level >= 0"):
        degrade(frames, -1.0, "blur")
    with pytest.raises(ShapeError, match=r"frames of shape \(T, 3, H, W\)"):
        degrade(frames[:, :2], 1.0, "blur")
    with pytest.raises(ConfigError, match="need the clip's cameras"):
        degrade(frames, 1.0, "texture", depths=depths)
    with pytest.raises(ConfigError, match="need depths="):
        degrade(frames, 1.0, "hallucination", cameras=cams)
    with pytest.raises(ShapeError, match="depths of shape"):
        degrade(frames, 1.0, "texture", cameras=cams, depths=depths[:, :, :4])
    with pytest.raises(ShapeError, match="2 cameras"):
        degrade(frames, 1.0, "pose_drift", cameras=(cams[0][:1], cams[1][:1]))
    with pytest.raises(ConfigError, match="feature_size > 0"):
        degrade(frames, 1.0, "texture", cameras=cams, depths=depths, feature_size=0.0)
