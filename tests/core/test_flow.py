from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import v2g
from tests.core.conftest import look_cameras


def _reference_flow(
    depth: torch.Tensor, src: v2g.Cameras, dst: v2g.Cameras
) -> tuple[torch.Tensor, torch.Tensor]:
    """Slow reference: project every pixel centre (j + 0.5, i + 0.5) one by one with explicit matrices."""
    _, _, height, width = depth.shape
    flow = torch.zeros(1, 2, height, width, dtype=torch.float64)
    inside = torch.zeros(1, 1, height, width, dtype=torch.bool)
    K_s, K_d = src.K[0].double(), dst.K[0].double()
    c2w_s, w2c_d = src.c2w[0].double(), dst.w2c[0].double()
    for i in range(height):
        for j in range(width):
            u, v, d = j + 0.5, i + 0.5, float(depth[0, 0, i, j])
            x_cam = torch.tensor(
                [(u - K_s[0, 2]) / K_s[0, 0] * d, (v - K_s[1, 2]) / K_s[1, 1] * d, d], dtype=torch.float64
            )
            x_world = c2w_s[:3, :3] @ x_cam + c2w_s[:3, 3]
            y = w2c_d[:3, :3] @ x_world + w2c_d[:3, 3]
            u2 = K_d[0, 0] * y[0] / y[2] + K_d[0, 2]
            v2 = K_d[1, 1] * y[1] / y[2] + K_d[1, 2]
            flow[0, 0, i, j], flow[0, 1, i, j] = u2 - u, v2 - v
            inside[0, 0, i, j] = bool(y[2] > 0 and 0 <= u2 < dst.width and 0 <= v2 < dst.height)
    return flow, inside


class TestGeometryInducedFlow:
    def test_identity_pose_gives_zero_flow(self):
        cams = look_cameras(1)
        depth = torch.rand(1, 1, 12, 16, dtype=torch.float64) + 1.0
        flow, valid = v2g.geometry_induced_flow(depth, cams, cams, depth)
        assert flow.abs().max() < 1e-10 and valid.all()

    @pytest.mark.parametrize(("t", "d"), [(0.1, 2.0), (-0.3, 5.0), (0.05, 0.7)])
    def test_x_translation_known_answer(self, t, d):
        fx = 20.0
        K = torch.tensor([[fx, 0, 8.0], [0, 22.0, 6.0], [0, 0, 1]], dtype=torch.float64)
        w2c = torch.eye(4, dtype=torch.float64)
        w2c[0, 3] = t  # X_dst = X_src + (t, 0, 0)
        src, dst = v2g.Cameras(K, torch.eye(4, dtype=torch.float64), 12, 16), v2g.Cameras(K, w2c, 12, 16)
        flow, valid = v2g.geometry_induced_flow(torch.full((1, 1, 12, 16), d, dtype=torch.float64), src, dst)
        shift = fx * t / d
        u_dst = torch.arange(16, dtype=torch.float64) + 0.5 + shift
        assert torch.equal(valid[0, 0], ((u_dst >= 0) & (u_dst < 16)).expand(12, 16))
        assert torch.allclose(flow[0, 0][valid[0, 0]], torch.tensor(shift, dtype=torch.float64))
        assert flow[0, 1].abs().max() < 1e-12

    def test_matches_pixel_by_pixel_reference(self):
        cams = look_cameras(2, cx_shift=1.3)
        torch.manual_seed(0)
        depth = 1.5 + torch.rand(1, 1, 12, 16, dtype=torch.float64) * 2
        flow, valid = v2g.geometry_induced_flow(depth, cams[0], cams[1])
        ref, inside = _reference_flow(depth, cams[0], cams[1])
        assert torch.equal(valid, inside)
        assert torch.allclose(flow[valid.expand_as(flow)], ref[inside.expand_as(ref)], atol=1e-9)

    def test_matches_reference_across_resolutions(self):
        cams = look_cameras(2, cx_shift=-0.8)
        dst = cams[1].resize(20, 24)
        depth = 2.0 + torch.linspace(0, 1, 12 * 16, dtype=torch.float64).view(1, 1, 12, 16)
        flow, valid = v2g.geometry_induced_flow(depth, cams[0], dst)
        ref, inside = _reference_flow(depth, cams[0], dst)
        assert torch.equal(valid, inside)
        assert torch.allclose(flow[valid.expand_as(flow)], ref[inside.expand_as(ref)], atol=1e-9)

    @settings(max_examples=25, deadline=None)
    @given(scale=st.floats(0.2, 5.0))
    def test_scaling_depth_and_translation_together_leaves_flow(self, scale):
        cams = look_cameras(2)
        depth = 1.0 + torch.rand(
            1, 1, 12, 16, dtype=torch.float64, generator=torch.Generator().manual_seed(1)
        )
        flow, valid = v2g.geometry_induced_flow(depth, cams[0], cams[1])
        scaled = []
        for c in (cams[0], cams[1]):
            w2c = c.w2c.clone()
            w2c[:, :3, 3] *= scale
            scaled.append(v2g.Cameras(c.K, w2c, c.height, c.width))
        flow_s, valid_s = v2g.geometry_induced_flow(depth * scale, scaled[0], scaled[1])
        assert torch.equal(valid, valid_s) and torch.allclose(flow, flow_s, atol=1e-9)

    def test_gradcheck_float64(self):
        cams = look_cameras(2, height=5, width=6)
        depth = (1.5 + torch.rand(1, 1, 5, 6, dtype=torch.float64)).requires_grad_()
        torch.autograd.gradcheck(lambda d: v2g.geometry_induced_flow(d, cams[0], cams[1])[0], (depth,))

    def test_occluder_in_front_of_the_target_is_masked(self):
        cams = look_cameras(2, step=0.05)
        depth_src = torch.full((1, 1, 12, 16), 4.0, dtype=torch.float64)
        depth_dst = torch.full((1, 1, 12, 16), 4.0, dtype=torch.float64)
        depth_dst[..., 4:8, 6:10] = 1.0  # an occluder only the target sees
        _, valid_free = v2g.geometry_induced_flow(
            depth_src, cams[0], cams[1], torch.full_like(depth_dst, 4.0)
        )
        _, valid = v2g.geometry_induced_flow(depth_src, cams[0], cams[1], depth_dst)
        flow, _ = v2g.geometry_induced_flow(depth_src, cams[0], cams[1])
        uv = v2g.pixel_grid(12, 16, dtype=torch.float64) + flow
        lands_on_occluder = ((uv[:, 0] >= 6) & (uv[:, 0] < 10) & (uv[:, 1] >= 4) & (uv[:, 1] < 8)).unsqueeze(
            1
        )
        assert lands_on_occluder.any()
        assert not valid[lands_on_occluder].any()
        assert torch.equal(valid, valid_free & ~lands_on_occluder)

    def test_tolerance_keeps_small_depth_noise_visible(self):
        cams = look_cameras(2)
        depth = torch.full((1, 1, 12, 16), 3.0, dtype=torch.float64)
        _, valid_clean = v2g.geometry_induced_flow(depth, cams[0], cams[1])
        _, valid_noisy = v2g.geometry_induced_flow(depth, cams[0], cams[1], depth * 0.97)
        assert torch.equal(valid_clean, valid_noisy)
        _, valid_far = v2g.geometry_induced_flow(depth, cams[0], cams[1], depth * 0.9)
        assert not valid_far.any()

    def test_invalid_depth_and_behind_camera_are_masked_without_nan(self):
        cams = look_cameras(2)
        depth = torch.full((1, 1, 12, 16), 2.0, dtype=torch.float64)
        depth[0, 0, 0, 0] = float("nan")
        depth[0, 0, 0, 1] = float("inf")
        depth[0, 0, 0, 2] = -1.0
        depth[0, 0, 0, 3] = 0.0
        depth.requires_grad_()
        flow, valid = v2g.geometry_induced_flow(depth, cams[0], cams[1])
        assert not valid[0, 0, 0, :4].any() and torch.isfinite(flow).all()
        flow.sum().backward()
        assert torch.isfinite(depth.grad).all()
        K = cams.K[:1]
        w2c = torch.eye(4, dtype=torch.float64)
        w2c[2, 3] = -10.0  # everything at depth 2 ends up behind the target camera
        _, valid_behind = v2g.geometry_induced_flow(
            depth.detach().nan_to_num(2.0, 2.0).clamp_min(2.0),
            v2g.Cameras(K, torch.eye(4, dtype=torch.float64), 12, 16),
            v2g.Cameras(K, w2c, 12, 16),
        )
        assert not valid_behind.any()

    def test_out_of_image_is_masked(self):
        K = torch.tensor([[20.0, 0, 8.0], [0, 20.0, 6.0], [0, 0, 1]], dtype=torch.float64)
        w2c = torch.eye(4, dtype=torch.float64)
        w2c[0, 3] = 0.2  # +4 px at depth 1: the last 4 columns leave the 16-pixel image
        flow, valid = v2g.geometry_induced_flow(
            torch.ones(1, 1, 12, 16, dtype=torch.float64),
            v2g.Cameras(K, torch.eye(4, dtype=torch.float64), 12, 16),
            v2g.Cameras(K, w2c, 12, 16),
        )
        assert valid[..., :12].all() and not valid[..., 12:].any()

    def test_batch_matches_single(self):
        cams = look_cameras(4)
        depth = 1.0 + torch.rand(2, 1, 12, 16, dtype=torch.float64)
        flow, valid = v2g.geometry_induced_flow(depth, cams[[0, 2]], cams[[1, 3]])
        for b, (s, d) in enumerate(((0, 1), (2, 3))):
            f1, v1 = v2g.geometry_induced_flow(depth[b : b + 1], cams[s], cams[d])
            assert torch.allclose(flow[b : b + 1], f1) and torch.equal(valid[b : b + 1], v1)

    def test_bad_inputs_raise(self):
        cams = look_cameras(2)
        with pytest.raises(v2g.ShapeError, match="channels-last"):
            v2g.geometry_induced_flow(torch.ones(1, 12, 16, 1), cams[0], cams[1])
        with pytest.raises(v2g.ShapeError, match="unsqueeze"):
            v2g.geometry_induced_flow(torch.ones(1, 12, 16), cams[0], cams[1])
        with pytest.raises(v2g.ShapeError, match="cameras.resize"):
            v2g.geometry_induced_flow(torch.ones(1, 1, 24, 32), cams[0], cams[1])
        with pytest.raises(v2g.ShapeError, match="expected 2 source and target cameras"):
            v2g.geometry_induced_flow(torch.ones(2, 1, 12, 16), cams[0], cams[1])
        with pytest.raises(v2g.ShapeError, match="floating"):
            v2g.geometry_induced_flow(torch.ones(1, 1, 12, 16, dtype=torch.int32), cams[0], cams[1])
        with pytest.raises(v2g.ShapeError, match="depth_dst"):
            v2g.geometry_induced_flow(
                torch.ones(1, 1, 12, 16, dtype=torch.float64), cams[0], cams[1], torch.ones(1, 1, 6, 8)
            )


def test_sample_at_reads_pixel_centres_exactly():
    image = torch.arange(12.0).view(1, 1, 3, 4)
    uv = v2g.pixel_grid(3, 4)
    assert torch.allclose(v2g.sample_at(image, uv), image, atol=1e-5)
    half = v2g.sample_at(image, uv + torch.tensor([0.5, 0.0]).view(1, 2, 1, 1))
    assert torch.allclose(half[..., :3], image[..., :3] + 0.5)
    assert math.isclose(float(v2g.pixel_grid(2, 2)[0, 0, 1, 1]), 1.5)
