"""Restorers: none, classical (exact propagation with exact depth), oracle (+ loader), registry, labels."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.data.scene import SceneNormalization
from v2g.reference_pipelines.demo_scene.oracle import demo_oracle
from v2g.reference_pipelines.loop.trajectories import look_at
from v2g.reference_pipelines.restorers.classical import ClassicalRestorer
from v2g.reference_pipelines.restorers.oracle import OracleRestorer, call_oracle, load_oracle
from v2g.reference_pipelines.restorers.protocol import ClipToRestore, Restorer
from v2g.reference_pipelines.restorers.registry import (
    available_restorers,
    make_restorer,
    register_restorer,
    restore_clip,
)

import v2g
from v2g.errors import ConfigError, ShapeError

H, W, F = 12, 16, 50.0


def plane_clip(shifts_px, depth=2.0, refs=(0,), T=None, seed=0):
    """Cameras translated along x so that a fronto-parallel plane at `depth` shifts by integer pixels."""
    T = len(shifts_px)
    K = torch.tensor([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]], dtype=torch.float64).repeat(T, 1, 1)
    w2c = torch.eye(4, dtype=torch.float64).repeat(T, 1, 1)
    w2c[:, 0, 3] = -torch.tensor(shifts_px, dtype=torch.float64) * depth / F  # centre at x = shift * d / f
    g = torch.Generator().manual_seed(seed)
    ref = torch.rand(3, H, W, generator=g, dtype=torch.float64)
    frames = torch.rand(T, 3, H, W, generator=g, dtype=torch.float64)  # "renders" that are wrong everywhere
    return ClipToRestore(
        frames=frames,
        depths=torch.full((T, 1, H, W), depth, dtype=torch.float64),
        alphas=torch.ones(T, 1, H, W, dtype=torch.float64),
        cameras=v2g.Cameras(K, w2c, H, W),
        references={r: ref for r in refs},
        clip_id="c0",
    )


def test_none_restorer():
    clip = plane_clip([0, 1])
    r = make_restorer("none")
    assert isinstance(r, Restorer) and r.name == "none"
    torch.testing.assert_close(r.restore(clip), clip.frames)


def test_classical_is_exact_at_the_reference_pose():
    clip = plane_clip([0, 2, 0])  # frame 2 has frame 0's (the reference's) pose but is not a reference frame
    out = ClassicalRestorer(temporal=0.0).restore(clip)
    torch.testing.assert_close(out[0], clip.references[0], atol=0, rtol=0)  # pinned
    torch.testing.assert_close(out[2], clip.references[0], atol=1e-9, rtol=0)  # warped through identity


def test_classical_warps_with_exact_depth():
    clip = plane_clip([0, 3])
    out = ClassicalRestorer(temporal=0.0).restore(clip)
    ref = clip.references[0]
    # Camera 1 sits 3 px (at this depth) to the right: its pixel j shows the reference's pixel j + 3.
    torch.testing.assert_close(out[1, :, :, : W - 3], ref[:, :, 3:], atol=1e-9, rtol=0)
    # No reference sees the last 3 columns: the render stays.
    torch.testing.assert_close(out[1, :, :, W - 2 :], clip.frames[1, :, :, W - 2 :], atol=1e-9, rtol=0)


def test_classical_blends_two_references_by_frame_position():
    clip = plane_clip([0, 0, 0, 0, 0], refs=(0, 4))
    clip.references[4] = torch.zeros(3, H, W, dtype=torch.float64)
    out = ClassicalRestorer(temporal=0.0).restore(clip)
    for t in range(5):
        w0, w1 = max(1 - t / 4, 0.05), max(1 - (4 - t) / 4, 0.05)
        expected = (
            clip.references[0] * w0 / (w0 + w1)
            if t not in (0, 4)
            else (clip.references[0] if t == 0 else clip.references[4])
        )
        torch.testing.assert_close(out[t], expected, atol=1e-9, rtol=0)


def test_classical_depth_test_rejects_occluded_pixels():
    clip = plane_clip([0, 0])
    clip.reference_depths[0] = torch.full(
        (1, H, W), 1.0, dtype=torch.float64
    )  # the reference saw something nearer
    out = ClassicalRestorer(temporal=0.0).restore(clip)
    torch.testing.assert_close(out[1], clip.frames[1], atol=1e-9, rtol=0)


def test_classical_on_the_demo_scene():
    eye0, eye1 = np.array([3.0, -0.6, 1.3]), np.array([3.0, -0.2, 1.4])
    target = np.array([-0.2, 0.0, 0.45])
    w2c = look_at(np.stack([eye0, eye1]), target, np.array([0.0, 0.0, 1.0]))
    K = torch.tensor([[70.0, 0, 40], [0, 70.0, 30], [0, 0, 1]], dtype=torch.float64).repeat(2, 1, 1)
    rgb, depth = call_oracle(demo_oracle, K, w2c, 60, 80)
    clip = ClipToRestore(
        frames=torch.zeros(2, 3, 60, 80),
        depths=depth,
        alphas=torch.ones(2, 1, 60, 80),
        cameras=(K.float(), w2c.float()),
        references={0: rgb[0]},
    )
    restorer = ClassicalRestorer(temporal=0.0)
    out = restorer.restore(clip)
    cams = v2g.Cameras(K.float(), w2c.float(), 60, 80)
    _, g = restorer._warp_from(rgb[:1], depth[:1], depth[1:], cams[1], cams[0])
    seen = (g > 0.99).expand(1, 3, -1, -1)[0]
    assert seen.float().mean() > 0.7
    err = float((out[1] - rgb[1]).abs()[seen].mean())
    unwarped = float((rgb[0] - rgb[1]).abs()[seen].mean())
    # What remains is bilinear resampling of point-sampled texture (it halves at twice the resolution).
    assert err < 0.05 and err < 0.6 * unwarped
    assert float(rgb[1].abs()[seen].mean()) > 0.2  # the render (zeros) was far off


def test_temporal_filter_reduces_flicker():
    g = torch.Generator().manual_seed(0)
    base = torch.rand(1, 3, H, W, generator=g, dtype=torch.float64)
    clip = plane_clip([0] * 8, refs=())
    clip.frames = (base + 0.1 * torch.randn(8, 3, H, W, generator=g, dtype=torch.float64)).clamp(0, 1)
    out = ClassicalRestorer(temporal=0.5).restore(clip)
    assert float((out - base).std()) < 0.8 * float((clip.frames - base).std())
    torch.testing.assert_close(ClassicalRestorer(temporal=0.0).restore(clip), clip.frames)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"depth_tol": 0}, "depth_tol > 0"),
        ({"strength": 2}, r"strength in \[0, 1\]"),
        ({"temporal": 1.0}, r"temporal in \[0, 1\)"),
        ({"min_frame_weight": 0}, "min_frame_weight"),
    ],
)
def test_classical_config_errors(kw, match):
    with pytest.raises(ConfigError, match=match):
        ClassicalRestorer(**kw)


def _demo_clip():
    w2c = look_at(
        np.array([[3.0, -0.5, 1.2], [2.8, 0.3, 1.3]]), np.array([-0.2, 0.0, 0.45]), np.array([0, 0, 1.0])
    )
    K = torch.tensor([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]).repeat(2, 1, 1)
    return ClipToRestore(
        frames=torch.rand(2, 3, 24, 32, generator=torch.Generator().manual_seed(0)),  # renders (not constant)
        depths=torch.zeros(2, 1, 24, 32),
        alphas=torch.zeros(2, 1, 24, 32),
        cameras=(K, w2c.float()),
        clip_id="r0c0",
    )


def test_oracle_restorer_and_labels():
    clip = _demo_clip()
    r = make_restorer("oracle")
    rgb, _depth = demo_oracle(clip.K.double().numpy(), clip.w2c.double().numpy(), 24, 32)
    out = r.restore(clip)
    torch.testing.assert_close(out, torch.from_numpy(rgb).permute(0, 3, 1, 2), atol=2e-6, rtol=0)
    res = restore_clip(r, clip, degrade_level=0.5, families="texture", seed=3)
    assert res.metadata == {
        "restorer": "oracle",
        "oracle": True,
        "degrade": {"level": 0.5, "families": ["texture"], "seed": 3},
    }
    assert res.clip_id == "r0c0" and not torch.equal(res.frames, out)
    plain = restore_clip(make_restorer("classical"), clip)
    assert plain.metadata == {"restorer": "classical", "oracle": False, "degrade": None}


def test_oracle_maps_normalised_cameras_back():
    clip = _demo_clip()
    norm = SceneNormalization((0.3, -0.1, 0.2), 0.5)
    clip_n = ClipToRestore(
        frames=clip.frames,
        depths=clip.depths,
        alphas=clip.alphas,
        cameras=(clip.K, norm.w2c_from_dataset(clip.w2c.double()).float()),
    )
    rgb, depth = OracleRestorer("demo").restore_with_depth(clip)
    rgb_n, depth_n = OracleRestorer("demo", normalization=norm).restore_with_depth(clip_n)
    torch.testing.assert_close(rgb_n, rgb, atol=1e-3, rtol=0)
    torch.testing.assert_close(depth_n, depth * 0.5, atol=1e-4, rtol=1e-4)


def test_load_oracle_and_errors():
    assert load_oracle("demo") is demo_oracle
    assert load_oracle("v2g.reference_pipelines.demo_scene.oracle:demo_oracle") is demo_oracle
    with pytest.raises(ConfigError, match="expected 'MODULE:CALLABLE'"):
        load_oracle("no_colon")
    with pytest.raises(ConfigError, match="cannot import module 'no_such_mod_xyz'"):
        load_oracle("no_such_mod_xyz:fn")
    with pytest.raises(ConfigError, match="has no attribute 'nope'"):
        load_oracle("math:nope")
    with pytest.raises(ConfigError, match="not a callable"):
        load_oracle("math:pi")
    bad = OracleRestorer(lambda K, w2c, h, w: (np.zeros((1, h, w, 3)), np.zeros((1, h, w))))
    with pytest.raises(ShapeError, match="expected rgb"):
        bad.restore(_demo_clip())
    with pytest.raises(ConfigError, match="expected a callable"):
        OracleRestorer(oracle=3)


def test_registry():
    assert {"none", "classical", "oracle"} <= set(available_restorers())
    assert make_restorer("classical", temporal=0.1).temporal == 0.1
    with pytest.raises(ConfigError, match="unknown restorer 'nope'"):
        make_restorer("nope")
    with pytest.raises(ConfigError, match="does not accept options"):
        make_restorer("none", strength=1)
    with pytest.raises(ConfigError, match="already registered"):
        register_restorer("none", lambda: None)
    with pytest.raises(ConfigError, match="without a restore"):
        make_restorer("builtins:dict")
    register_restorer("none", type(make_restorer("none")), replace=True)
    assert make_restorer("v2g.reference_pipelines.restorers.none:NoneRestorer").name == "none"


def _ray_oracle(K, w2c, height, width):
    """rgb = an affine function of each pixel centre's ray direction (x/z, y/z): its area average over 2 x 2 fine
    pixels is exactly the coarse pixel's value when the fine cameras are the exact resize."""
    j, i = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rx = (j[None] - K[:, 0, 2, None, None]) / K[:, 0, 0, None, None]
    ry = (i[None] - K[:, 1, 2, None, None]) / K[:, 1, 1, None, None]
    rgb = np.stack([0.5 + 0.3 * rx, 0.5 + 0.3 * ry, 0.5 + 0.1 * rx - 0.1 * ry], -1).astype(np.float32)
    return rgb, np.full((len(K), height, width), 2.0, np.float32)


def test_oracle_at_twice_the_size_is_the_exact_fine_view():
    from v2g.reference_pipelines.restorers.oracle import oracle_scale

    assert [
        oracle_scale(n) for n in ("oracle", "oracle-2x", "oracle-8x", "oracle-9x", "oracle-x", "classical")
    ] == [
        1,
        2,
        8,
        None,
        None,
        None,
    ]
    clip = _demo_clip()
    coarse = make_restorer("oracle", oracle=_ray_oracle).restore(clip)
    fine_r = make_restorer("oracle-2x", oracle=_ray_oracle)
    assert fine_r.name == "oracle-2x" and fine_r.is_oracle
    fine = fine_r.restore(clip)
    assert fine.shape == (2, 3, 48, 64)
    torch.testing.assert_close(v2g.resolution.resize_frames(fine, 24, 32), coarse, atol=1e-6, rtol=0)
    res = restore_clip(fine_r, clip, degrade_level=0.5, families="texture", seed=3)
    assert res.frames.shape == (2, 3, 48, 64) and res.metadata["restorer"] == "oracle-2x"
    assert (res.cameras.height, res.cameras.width) == (48, 64)
    torch.testing.assert_close(res.cameras.K[:, :2], clip.K[:, :2] * 2, atol=1e-6, rtol=0)
    with pytest.raises(ConfigError, match="scale an integer"):
        OracleRestorer(oracle=_ray_oracle, scale=0)
    from v2g.reference_pipelines.bench.methods import parse_method

    assert parse_method("v2g:oracle-2x+texture").oracle  # labelled as ground truth like the oracle


def test_smaller_restorer_output_is_still_an_error():
    class Half:
        name = "half"

        def restore(self, clip):
            return clip.frames[..., ::2, ::2]

    with pytest.raises(ShapeError, match="cameras are for 24x32"):
        restore_clip(Half(), _demo_clip())
