"""Hostile restorer and oracle outputs: every one is refused with an error that names the producer, the frame and
the fix, before a pseudo-view or a teacher flow is made from it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from v2g.reference_pipelines.restorers.degrade import degrade
from v2g.reference_pipelines.restorers.oracle import OracleRestorer, call_oracle
from v2g.reference_pipelines.restorers.protocol import ClipToRestore
from v2g.reference_pipelines.restorers.registry import DegradingRestorer, make_restorer, restore_clip

import v2g
from v2g.errors import InputError, ShapeError, V2GError

T, H, W = 4, 12, 16


def _clip(T=T):
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[12.0, 0, W / 2], [0, 12.0, H / 2], [0, 0, 1]]).expand(T, 3, 3)
    w2c = torch.eye(4).repeat(T, 1, 1)
    w2c[:, 0, 3] = torch.linspace(0, 0.2, T)
    return ClipToRestore(
        frames=torch.rand(T, 3, H, W, generator=g),
        depths=torch.full((T, 1, H, W), 2.0),
        alphas=torch.ones(T, 1, H, W),
        cameras=(K, w2c),  # a plain pair: the check builds the Cameras itself
        clip_id="r0c1",
    )


class Returns:
    """A restorer that returns ``fn(clip)``."""

    def __init__(self, fn, name="hostile"):
        self.fn, self.name = fn, name

    def restore(self, clip):
        return self.fn(clip)


class ReturnsWithDepth(Returns):
    def restore_with_depth(self, clip):
        return self.fn(clip)


def _frame2(x, value):
    x = x.clone()
    x[2] = value
    return x


HOSTILE = [
    ("none", lambda c: None, ShapeError, r"must be a torch.Tensor .*got NoneType"),
    ("numpy", lambda c: c.frames.numpy(), ShapeError, "must be a torch.Tensor"),
    ("nan-frame", lambda c: _frame2(c.frames, float("nan")), InputError, r"frame 2 contains NaN"),
    (
        "inf-pixel",
        lambda c: c.frames.index_put((torch.tensor([3]),), torch.tensor(float("inf"))),
        InputError,
        r"frame 3 contains NaN or inf",
    ),
    (
        "0..255",
        lambda c: c.frames * 255,
        InputError,
        r"frame 0 has values in .*look like 0\.\.255: divide by 255",
    ),
    ("-1..1", lambda c: c.frames * 2 - 1, InputError, r"look like \[-1, 1\]"),
    ("uint8", lambda c: (c.frames * 255).to(torch.uint8), ShapeError, r"dtype torch.uint8.*divide by 255"),
    ("constant", lambda c: _frame2(c.frames, 0.5), InputError, r"frame 2 is constant"),
    ("black", lambda c: torch.zeros_like(c.frames), InputError, r"frame 0 is constant"),
    ("short", lambda c: c.frames[:-1], ShapeError, r"3 frames but 4 cameras"),
    ("channels-last", lambda c: c.frames.permute(0, 2, 3, 1), ShapeError, r"channels-last"),
    ("one-frame", lambda c: c.frames[0], ShapeError, r"\(T, 3, H, W\)"),
    (
        "transposed",
        lambda c: c.frames.transpose(2, 3),
        ShapeError,
        r"are 16x12 but the cameras are for 12x16",
    ),
    ("gray", lambda c: c.frames[:, :1], ShapeError, r"\(T, 3, H, W\)"),
]


@pytest.mark.parametrize(("fn", "error", "match"), [h[1:] for h in HOSTILE], ids=[h[0] for h in HOSTILE])
def test_restorer_output_is_validated(fn, error, match):
    with pytest.raises(error, match=match) as e:
        restore_clip(Returns(fn), _clip())
    assert "restorer 'hostile' on clip 'r0c1'" in str(e.value) and isinstance(e.value, V2GError)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("level", [0.0, 0.5])
def test_validation_comes_before_degrade(level):
    """Degrade clamps to [0, 1]: a 0..255 clip must be refused before it could be clipped to white."""
    with pytest.raises(InputError, match="0..255"):
        restore_clip(Returns(lambda c: c.frames * 255), _clip(), degrade_level=level, families="flicker")


@pytest.mark.parametrize(
    ("out", "error", "match"),
    [
        (lambda c: None, ShapeError, r"must return a \(frames .*got NoneType"),
        (lambda c: c.frames, ShapeError, r"must return a \(frames .*got Tensor"),
        (lambda c: (c.frames,), ShapeError, r"got tuple of 1"),
        (lambda c: (c.frames, c.depths, c.alphas), ShapeError, r"got tuple of 3"),
        (lambda c: (c.frames, _frame2(c.depths, float("nan"))), InputError, r"frame 2 has NaN or inf depth"),
        (lambda c: (c.frames, c.depths[:, 0]), ShapeError, r"depth .* must have shape \(4, 1, 12, 16\)"),
        (lambda c: (c.frames, (c.depths * 1000).to(torch.int32)), ShapeError, "integer depth"),
        (lambda c: (c.frames * 255, c.depths), InputError, "0..255"),
    ],
)
def test_restore_with_depth_output_is_validated(out, error, match):
    with pytest.raises(error, match=match) as e:
        restore_clip(ReturnsWithDepth(out), _clip())
    assert "restorer 'hostile'" in str(e.value)


def test_empty_depth_is_not_invalid():
    """0 marks empty depth; negative depth is empty too; only non-finite depth where it is non-zero is an error."""

    def out(c):
        d = c.depths.clone()
        d[0, 0, 0, :2] = torch.tensor([0.0, -1.0])
        return c.frames, d

    res = restore_clip(ReturnsWithDepth(out), _clip())
    assert res.depth is not None and float(res.depth[0, 0, 0, 0]) == 0.0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 1e-3), st.floats(1.01, 300.0))
def test_valid_frames_pass_unchanged_and_scaled_ones_fail(seed, overshoot, gain):
    """Frames in [0, 1] (with overshoot up to the tolerance) come back bit for bit; any gain that leaves the range
    is refused."""
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(T, 3, H, W, generator=g, dtype=torch.float64)
    frames[0, 0, 0, 0] = 1.0 + overshoot
    clip = _clip()
    out = restore_clip(Returns(lambda c: frames), clip)
    assert torch.equal(out.frames, frames)
    big = frames / frames.max() * gain  # max exactly `gain` > 1 + tol
    with pytest.raises(InputError, match=r"frame \d has values in"):
        restore_clip(Returns(lambda c: big), clip)


def test_built_in_restorers_pass_the_check():
    clip = _clip()
    for name in ("none", "classical"):
        out = restore_clip(make_restorer(name), clip)
        assert out.frames.shape == clip.frames.shape and out.metadata["restorer"] == name


# -- oracles --------------------------------------------------------------------------------------------------------
def good_oracle(K, w2c, height, width):
    rng = np.random.default_rng(0)
    n = len(K)
    return rng.random((n, height, width, 3), dtype=np.float32), np.full((n, height, width), 2.0, np.float32)


def _variant(change):
    def oracle(K, w2c, height, width):
        return change(*good_oracle(K, w2c, height, width))

    oracle.__qualname__ = "hostile_oracle"
    return oracle


def _nan_depth(rgb, d):
    d[1, 2, 3] = np.nan
    return rgb, d


ORACLES = [
    ("none", lambda rgb, d: None, ShapeError, r"return a pair .*got NoneType"),
    ("one-array", lambda rgb, d: rgb, ShapeError, r"return a pair .*got ndarray"),
    ("one-tuple", lambda rgb, d: (rgb,), ShapeError, r"got tuple of 1"),
    ("dict", lambda rgb, d: {"rgb": rgb, "depth": d}, ShapeError, r"got dict"),
    ("uint8", lambda rgb, d: ((rgb * 255).astype(np.uint8), d), ShapeError, r"torch.uint8.*divide by 255"),
    ("0..255", lambda rgb, d: (rgb * 255, d), InputError, r"look like 0\.\.255"),
    (
        "nan-rgb",
        lambda rgb, d: (np.where(np.arange(len(rgb))[:, None, None, None] == 1, np.nan, rgb), d),
        InputError,
        r"frame 1 contains NaN",
    ),
    ("constant", lambda rgb, d: (np.full_like(rgb, 0.3), d), InputError, "frame 0 is constant"),
    ("nan-depth", _nan_depth, InputError, r"frame 1 has NaN or inf depth"),
    ("int-depth", lambda rgb, d: (rgb, d.astype(np.uint16)), ShapeError, "float depth"),
    ("chw", lambda rgb, d: (rgb.transpose(0, 3, 1, 2), d), ShapeError, r"expected rgb \(3, 12, 16, 3\)"),
    ("no-time", lambda rgb, d: (rgb[0], d[0]), ShapeError, r"expected rgb \(3, 12, 16, 3\)"),
    ("strings", lambda rgb, d: (rgb.astype(str), d), ShapeError, "expected float rgb"),
]


@pytest.mark.parametrize(("change", "error", "match"), [o[1:] for o in ORACLES], ids=[o[0] for o in ORACLES])
def test_oracle_output_is_validated(change, error, match):
    K = torch.tensor([[12.0, 0, W / 2], [0, 12.0, H / 2], [0, 0, 1]]).expand(3, 3, 3)
    with pytest.raises(error, match=match) as e:
        call_oracle(_variant(change), K, torch.eye(4).repeat(3, 1, 1), H, W)
    assert "oracle " in str(e.value) and "hostile_oracle" in str(e.value) and "\n" not in str(e.value)


def test_oracle_restorer_reports_through_restore_clip():
    restorer = OracleRestorer(_variant(lambda rgb, d: (rgb * 255, d)))
    with pytest.raises(InputError, match="hostile_oracle.*0..255"):
        restore_clip(restorer, _clip())


def test_oracle_overshoot_within_tolerance_is_clipped():
    out_rgb, out_d = call_oracle(
        _variant(lambda rgb, d: (rgb * (1 + 5e-4), np.where(d > 0, d, -1))),
        torch.eye(3).expand(2, 3, 3),
        torch.eye(4).repeat(2, 1, 1),
        H,
        W,
    )
    assert float(out_rgb.max()) <= 1.0 and out_rgb.dtype == torch.float32 and float(out_d.min()) >= 0


# -- one restore-then-degrade ---------------------------------------------------------------------------------------
def test_degrading_restorer_is_restore_clip():
    clip = _clip()
    inner = Returns(lambda c: c.frames, name="same")
    dr = DegradingRestorer(inner, ("flicker", "texture"), 0.5, 7)
    got = dr.restore(clip)
    want = restore_clip(inner, clip, degrade_level=0.5, families=("flicker", "texture"), seed=7)
    manual = degrade(
        clip.frames,
        0.5,
        ("flicker", "texture"),
        seed=7,
        clip_id="r0c1",
        depths=clip.depths,
        cameras=v2g.Cameras(*clip.cameras, H, W),
    )
    assert torch.equal(got, want.frames) and torch.equal(got, manual)
    assert dr.clips["r0c1"]["true_depth"] is False and torch.equal(dr.clips["r0c1"]["depth"], clip.depths)
    assert torch.equal(DegradingRestorer(inner, (), 0.5, 7).restore(clip), clip.frames)
    with pytest.raises(InputError, match="restorer 'bad'"):
        DegradingRestorer(Returns(lambda c: c.frames * 255, name="bad"), (), 0.0, 0).restore(clip)
