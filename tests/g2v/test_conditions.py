"""The Flow-Geometry condition builder on inputs with known answers."""

from __future__ import annotations

import math

import pytest
import torch
from v2g.reference_pipelines.g2v.conditions import (
    adjacent_flows,
    align_scale_shift,
    build_flow_geometry,
    depth_consistency,
    depth_gradient,
    endpoint_correspondences,
    latent_frame_indices,
    normalize_flow,
    to_token_grid,
)

from v2g.errors import ConfigError, ShapeError


def _depth(T: int = 3, H: int = 16, W: int = 24) -> torch.Tensor:
    torch.manual_seed(0)
    return 1.0 + 3.0 * torch.rand(T, 1, H, W, dtype=torch.float64)


class TestAlignScaleShift:
    def test_recovers_affine(self) -> None:
        tgt = _depth()
        pred = (tgt - 3.0) / 2.0  # tgt = 2 pred + 3
        s, t = align_scale_shift(pred, tgt, torch.ones_like(tgt, dtype=torch.bool))
        torch.testing.assert_close(s, torch.full((3,), 2.0, dtype=torch.float64))
        torch.testing.assert_close(t, torch.full((3,), 3.0, dtype=torch.float64))

    def test_degenerate_frame_falls_back(self) -> None:
        tgt = _depth(T=1)
        s, t = align_scale_shift(torch.zeros_like(tgt), tgt, torch.ones_like(tgt, dtype=torch.bool))
        assert s.item() == 1.0 and t.item() == pytest.approx(tgt.mean().item())
        s, t = align_scale_shift(tgt, tgt, torch.zeros_like(tgt, dtype=torch.bool))
        assert s.item() == 1.0 and t.item() == 0.0


class TestDepthConsistency:
    def test_exact_disparity_gives_one_and_empty_gives_zero(self) -> None:
        d = _depth()
        d[:, :, :4] = 0  # empty rows
        mono = 5.0 / d.clamp_min(1e-9) + 0.2  # affine in disparity
        mono[:, :, :4] = 0.1
        m = depth_consistency(d, mono, mono_is_disparity=True)
        assert torch.all(m[:, :, :4] == 0)
        torch.testing.assert_close(m[:, :, 4:], torch.ones_like(m[:, :, 4:]))

    def test_corrupted_region_is_flagged_with_known_value(self) -> None:
        d = _depth(T=1, H=32, W=32)
        mono_depth = 0.5 * d + 0.1
        d_bad = d.clone()
        d_bad[:, :, 8:14, 8:14] *= 1.5  # the render is 50 % too far in a blob (3.5 % of pixels)
        m = depth_consistency(d_bad, mono_depth, mono_is_disparity=False, rel_scale=0.1)
        good = torch.ones_like(m, dtype=torch.bool)
        good[:, :, 8:14, 8:14] = False
        torch.testing.assert_close(m[good], torch.ones_like(m[good]))  # the trimmed refit ignores the blob
        # aligned = d, render = 1.5 d: |d - 1.5 d| / (1.5 d) = 1/3 -> exp(-10/3)
        torch.testing.assert_close(m[~good], torch.full_like(m[~good], math.exp(-10 / 3)))

    def test_alpha_threshold(self) -> None:
        d = _depth(T=1)
        a = torch.ones_like(d)
        a[..., :5] = 0.2
        m = depth_consistency(d, 1 / d, a, alpha_min=0.5)
        assert torch.all(m[..., :5] == 0) and torch.all(m[..., 5:] > 0.999)

    def test_errors(self) -> None:
        d = _depth()
        with pytest.raises(ShapeError, match="expected mono of shape"):
            depth_consistency(d, d[:, :, :4])
        with pytest.raises(ShapeError, match="expected alphas"):
            depth_consistency(d, d, d[:1])
        with pytest.raises(ShapeError, match="rendered_depth of shape"):
            depth_consistency(d[:, 0], d[:, 0])
        with pytest.raises(ConfigError, match="rel_scale > 0"):
            depth_consistency(d, d, rel_scale=0.0)


class TestDepthGradient:
    def test_step_edge(self) -> None:
        mono = torch.zeros(1, 1, 12, 20, dtype=torch.float64)
        mono[..., 10:] = 4.0
        g = depth_gradient(mono)
        assert g.min() >= 0 and g.max() <= 1
        torch.testing.assert_close(g[..., 9:11], torch.ones_like(g[..., 9:11]))  # the edge columns
        assert g[..., :8].abs().max() < 1e-6 and g[..., 12:].abs().max() < 1e-6

    def test_constant_is_zero(self) -> None:
        assert torch.all(depth_gradient(torch.full((2, 1, 8, 8), 3.0)) == 0)


class TestNormalizeFlow:
    def test_known_values(self) -> None:
        f = torch.zeros(1, 2, 480, 720)
        f[:, 0] = 15.0  # s_x = 60 -> sqrt(1/4)
        f[:, 1] = -36.0 * 4  # beyond s_y -> clipped
        out = normalize_flow(f)
        torch.testing.assert_close(out[:, 0], torch.full_like(out[:, 0], 0.5))
        torch.testing.assert_close(out[:, 1], torch.full_like(out[:, 1], -1.0))

    def test_scales_with_size(self) -> None:
        f = torch.full((1, 2, 48, 72), 1.5)  # 15 px at 720 wide is 1.5 px at 72 wide
        out = normalize_flow(f)
        assert out[0, 0, 0, 0].item() == pytest.approx(0.5)
        assert out[0, 1, 0, 0].item() == pytest.approx(math.sqrt(1.5 / 3.6))

    def test_error(self) -> None:
        with pytest.raises(ShapeError, match=r"expected flow of shape \(T, 2, H, W\)"):
            normalize_flow(torch.zeros(1, 3, 4, 4))


def _stub_teacher(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Flow = (mean(b) - mean(a)) in x and a constant 1 in y: order-sensitive and known."""
    dx = (b.mean((1, 2, 3)) - a.mean((1, 2, 3))).view(-1, 1, 1)
    return torch.stack([dx.expand(-1, *a.shape[-2:]), torch.ones(a.shape[0], *a.shape[-2:])], 1)


class TestAdjacentAndBuild:
    def test_adjacent_flows_pairs_and_chunks(self) -> None:
        frames = torch.stack([torch.full((3, 8, 8), float(i) / 10) for i in range(7)])
        f = adjacent_flows(frames, _stub_teacher, chunk=4)
        assert f.shape == (6, 2, 8, 8)
        torch.testing.assert_close(f[:, 0], torch.full((6, 8, 8), 0.1))

    def test_adjacent_flow_errors(self) -> None:
        with pytest.raises(ShapeError, match="at least 2 frames"):
            adjacent_flows(torch.rand(1, 3, 8, 8), _stub_teacher)
        with pytest.raises(ShapeError, match="the teacher returned"):
            adjacent_flows(torch.rand(3, 3, 8, 8), lambda a, b: torch.zeros(1, 2, 8, 8))

    def test_build_channels(self) -> None:
        T, H, W = 5, 16, 24
        d = _depth(T, H, W)
        flows = torch.zeros(T - 1, 2, H, W, dtype=torch.float64)
        flows[:, 0] = 0.5 * 60 * W / 720 * 0.25  # -> sqrt(0.125)
        q = build_flow_geometry(d, 1 / d, flows)
        assert q.shape == (T, 4, H, W)
        torch.testing.assert_close(q[:, 0], torch.ones(T, H, W, dtype=torch.float64))
        torch.testing.assert_close(q[:, 1], depth_gradient(1 / d)[:, 0])
        torch.testing.assert_close(
            q[:-1, 2], torch.full((T - 1, H, W), math.sqrt(0.125), dtype=torch.float64)
        )
        assert torch.all(q[-1, 2:] == 0) and torch.all(q[:, 3] == 0)
        with pytest.raises(ShapeError, match="expected flows of shape"):
            build_flow_geometry(d, 1 / d, flows[:2])


class TestTokenGridAndCorrespondences:
    def test_latent_frames(self) -> None:
        assert latent_frame_indices(49) == list(range(0, 49, 4)) and len(latent_frame_indices(49)) == 13
        with pytest.raises(ShapeError, match="4 k \\+ 1"):
            latent_frame_indices(48)
        x = torch.arange(9, dtype=torch.float32).view(9, 1, 1, 1).expand(9, 2, 8, 8)
        g = to_token_grid(x, (2, 2))
        assert g.shape == (3, 2, 2, 2) and g[:, 0, 0, 0].tolist() == [0.0, 4.0, 8.0]

    def test_reprojection_known_shift(self) -> None:
        # Fronto-parallel plane at z = 4, camera 1 translated by +0.5 in x (w2c t = -0.5): u shifts by -f 0.5
        # / 4.
        T, H, W, f = 5, 32, 48, 40.0
        K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]]).expand(T, 3, 3).clone()
        w2c = torch.eye(4).expand(T, 4, 4).clone()
        w2c[:, 0, 3] = -torch.linspace(0, 0.5, T)
        depth = torch.full((T, 1, H, W), 4.0)
        coords, valid = endpoint_correspondences(depth, (K, w2c), [0, 4], (0, T - 1), (4, 6))
        xs = (torch.arange(6) + 0.5) * (W / 6)
        assert coords.shape == (2, 2, 4, 6, 2)
        assert valid[0, 0].all() and valid[1, 1].all()  # same camera
        # a shift of 5 px pushes the outermost token centre (4 px from the border) out of the image
        assert not valid[1, 0, :, 0].any() and valid[1, 0, :, 1:].all()
        assert not valid[0, 1, :, -1].any() and valid[0, 1, :, :-1].all()
        # frame 0 -> endpoint 0 is the identity; frame 0 -> endpoint 1 moves by -f 0.5 / 4 = -5 px
        torch.testing.assert_close(coords[0, 0, 0, :, 0], xs / W)
        torch.testing.assert_close(coords[1, 0, 0, :, 0], (xs - 5.0) / W)
        torch.testing.assert_close(coords[0, 1, 0, :, 0], (xs + 5.0) / W)
        ys = (torch.arange(4) + 0.5) * (H / 4)
        torch.testing.assert_close(coords[1, 0, :, 0, 1], ys / H)

    def test_empty_depth_is_invalid(self) -> None:
        T, H, W = 5, 16, 16
        K = torch.tensor([[20.0, 0, 8], [0, 20, 8], [0, 0, 1]]).expand(T, 3, 3).clone()
        w2c = torch.eye(4).expand(T, 4, 4).clone()
        depth = torch.full((T, 1, H, W), 2.0)
        depth[:, :, :, :8] = 0
        _, valid = endpoint_correspondences(depth, (K, w2c), [0, 4], (0, 4), (2, 2))
        assert not valid[..., 0].any() and valid[..., 1].all()
        with pytest.raises(ShapeError, match="expected 5 cameras"):
            endpoint_correspondences(depth, (K[:2], w2c[:2]), [0], (0, 4), (2, 2))
