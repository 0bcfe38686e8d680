from __future__ import annotations

import math

import pytest
import torch

import v2g
from tests.core.conftest import look_cameras


def _rot(axis: int, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    r = torch.eye(3, dtype=torch.float64)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


class TestCameras:
    def test_unbatched_inputs_get_a_batch_axis(self):
        cams = v2g.Cameras(torch.eye(3) * 10 + torch.diag(torch.tensor([0, 0, -9.0])), torch.eye(4), 8, 8)
        assert cams.K.shape == (1, 3, 3) and cams.w2c.shape == (1, 4, 4) and len(cams) == 1

    def test_c2w_round_trip_and_centres(self):
        cams = look_cameras(4)
        assert torch.allclose(
            cams.w2c @ cams.c2w, torch.eye(4, dtype=torch.float64).expand(4, 4, 4), atol=1e-12
        )
        assert torch.allclose(cams.centers[:, 0], torch.tensor([0.0, 0.1, 0.2, 0.3], dtype=torch.float64))

    def test_opengl_constructor_flips_y_and_z(self):
        K = torch.tensor([[10.0, 0, 8], [0, 10.0, 6], [0, 0, 1]], dtype=torch.float64)
        c2w_gl = torch.eye(4, dtype=torch.float64)
        c2w_gl[:3, 3] = torch.tensor(
            [0.0, 0.0, 5.0]
        )  # OpenGL camera at z = 5 looking down -z: sees the origin
        cams = v2g.Cameras.from_opengl_c2w(K, c2w_gl, 12, 16)
        uv, z = cams.project(torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64))
        assert z.item() == pytest.approx(5.0)
        # world +y is up in this OpenGL frame, so the point appears above the centre (smaller v)
        assert uv[0, 0, 0].item() == pytest.approx(8.0) and uv[0, 0, 1].item() == pytest.approx(
            6.0 - 10.0 / 5.0
        )

    def test_project_matches_hand_formula(self):
        cams = look_cameras(3, cx_shift=1.5)
        pts = torch.tensor([[0.3, -0.2, 3.0], [1.0, 0.5, 5.0]], dtype=torch.float64)
        uv, z = cams.project(pts)
        for b in range(3):
            for n in range(2):
                cam = cams.w2c[b, :3, :3] @ pts[n] + cams.w2c[b, :3, 3]
                u = cams.K[b, 0, 0] * cam[0] / cam[2] + cams.K[b, 0, 2]
                v = cams.K[b, 1, 1] * cam[1] / cam[2] + cams.K[b, 1, 2]
                assert torch.allclose(uv[b, n], torch.stack([u, v])) and torch.isclose(z[b, n], cam[2])
        back = cams.unproject(uv, z)
        assert torch.allclose(back, pts.expand(3, 2, 3), atol=1e-10)

    def test_resize_keeps_the_image_rectangle(self):
        cams = look_cameras(2, height=12, width=16, cx_shift=0.7)
        pts = torch.tensor([[0.2, 0.1, 2.0]], dtype=torch.float64)
        uv, _ = cams.project(pts)
        big = cams.resize(36, 64)
        uv_big, _ = big.project(pts)
        assert big.height == 36 and big.width == 64
        assert torch.allclose(uv_big[..., 0], uv[..., 0] * 4) and torch.allclose(
            uv_big[..., 1], uv[..., 1] * 3
        )
        assert big.K[0, 0, 2].item() == pytest.approx(cams.K[0, 0, 2].item() * 4)

    def test_crop_shifts_the_principal_point(self):
        cams = look_cameras(1, height=12, width=16)
        crop = cams.crop(3, 2, 8, 10)
        assert (crop.height, crop.width) == (8, 10)
        assert crop.K[0, 0, 2].item() == pytest.approx(cams.K[0, 0, 2].item() - 3)
        assert crop.K[0, 1, 2].item() == pytest.approx(cams.K[0, 1, 2].item() - 2)
        pts = torch.tensor([[0.1, 0.1, 2.0]], dtype=torch.float64)
        assert torch.allclose(
            crop.project(pts)[0], cams.project(pts)[0] - torch.tensor([3.0, 2.0], dtype=torch.float64)
        )

    def test_indexing_and_to(self):
        cams = look_cameras(5)
        assert len(cams[1]) == 1 and len(cams[1:4]) == 3 and len(cams[[0, 2]]) == 2
        assert len(cams[torch.tensor([4, 0])]) == 2 and torch.equal(cams[-1].w2c, cams.w2c[4:])
        assert cams.to(dtype=torch.float32).K.dtype == torch.float32
        assert len(v2g.Cameras.cat([cams[0], cams[1:]])) == 5
        with pytest.raises(IndexError, match="out of range"):
            cams[5]

    @pytest.mark.parametrize(
        ("K", "w2c", "match"),
        [
            (torch.eye(3)[:2], torch.eye(4), r"K of shape \(B, 3, 3\)"),
            (torch.eye(3), torch.eye(4)[:3], r"3x4 \[R\|t\] needs the row"),
            (torch.eye(3).expand(2, 3, 3), torch.eye(4), "batch 2 but w2c has batch 1"),
            (torch.eye(3, dtype=torch.int64), torch.eye(4), "floating"),
            (torch.diag(torch.tensor([-1.0, 1.0, 1.0])), torch.eye(4), "positive focal"),
            (torch.eye(3), torch.diag(torch.tensor([2.0, 2.0, 2.0, 1.0])), "not orthonormal"),
            (torch.eye(3), torch.diag(torch.tensor([1.0, 1.0, -1.0, 1.0])), "reflection"),
            (
                torch.eye(3),
                torch.tensor([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]),
                "last row",
            ),
        ],
    )
    def test_bad_matrices_raise(self, K, w2c, match):
        with pytest.raises(v2g.V2GError, match=match):
            v2g.Cameras(K, w2c, 8, 8)

    def test_bad_sizes_raise(self):
        with pytest.raises(v2g.ConfigError, match="positive image size"):
            v2g.Cameras(torch.eye(3), torch.eye(4), 0, 8)
        cams = look_cameras(1)
        with pytest.raises(v2g.ConfigError, match="leaves the"):
            cams.crop(10, 0, 12, 16)
        with pytest.raises(v2g.ConfigError, match="positive size"):
            cams.resize(0, 3)
        with pytest.raises(v2g.ShapeError, match="one image size"):
            v2g.Cameras.cat([cams, cams.resize(6, 8)])
        with pytest.raises(v2g.ShapeError, match="torch.Tensor"):
            v2g.Cameras([[1, 0, 0]], torch.eye(4), 8, 8)
        with pytest.raises(v2g.ConfigError, match="not a rigid"):
            v2g.Cameras.from_c2w(torch.eye(3), torch.eye(4) * 2, 8, 8)

    def test_errors_are_builtin_subclasses(self):
        with pytest.raises(ValueError):
            v2g.Cameras(torch.eye(2), torch.eye(4), 8, 8)

    def test_rotated_pose_is_rigid(self):
        w2c = torch.eye(4, dtype=torch.float64)
        w2c[:3, :3] = _rot(0, 0.3) @ _rot(1, -1.1) @ _rot(2, 2.0)
        w2c[:3, 3] = torch.tensor([1.0, -2.0, 3.0])
        cams = v2g.Cameras(
            torch.eye(3, dtype=torch.float64) * 5
            + torch.diag(torch.tensor([0, 0, -4.0], dtype=torch.float64)),
            w2c,
            8,
            8,
        )
        assert torch.allclose(cams.c2w[0] @ w2c, torch.eye(4, dtype=torch.float64), atol=1e-12)


class TestOneProjection:
    """Projection, back-projection and the z ~ 0 rule live in v2g.cameras; the flow, v2g.eval and the restorers'
    warps use them (known answers, and one rule at the MIN_DEPTH boundary)."""

    def test_perspective_divide_known_answer_and_rule(self):
        from v2g.cameras import MIN_DEPTH, perspective_divide

        z = torch.tensor([2.0, 0.0, -1.0, MIN_DEPTH, 2 * MIN_DEPTH], dtype=torch.float64, requires_grad=True)
        p = torch.stack([4.0 * z.detach() + 0 * z, 6.0 * torch.ones_like(z), z], -1)
        uv, zz, ok = perspective_divide(p)
        assert ok[:, 0].tolist() == [True, False, False, False, True]
        assert uv[0].tolist() == [4.0, 3.0] and uv[1].tolist() == [0.0, 6.0]  # not in front: divided by 1
        assert torch.isfinite(uv).all() and torch.equal(zz[:, 0], z)
        uv.sum().backward()
        assert torch.isfinite(z.grad).all()  # no blow-up at z = 0

    def test_pair_projection_known_answer(self):
        from v2g.cameras import perspective_divide

        K = torch.tensor([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]], dtype=torch.float64)
        src = v2g.Cameras(K, torch.eye(4, dtype=torch.float64), 48, 64)
        w2c = torch.eye(4, dtype=torch.float64)
        w2c[0, 3] = -1.0  # the target camera sits 1 unit to the right (+x) of the source
        dst = v2g.Cameras(K, w2c, 48, 64)
        m, b = src.pair_projection(dst)
        d = 4.0  # the principal point at depth 4 is world (0, 0, 4): seen 100 * (-1) / 4 = 25 px left of centre
        uv, z, ok = perspective_divide(
            d * (m[0] @ torch.tensor([32.0, 24.0, 1.0], dtype=torch.float64)) + b[0]
        )
        assert uv.tolist() == [7.0, 24.0] and z.item() == 4.0 and bool(ok)

    def test_pair_projection_is_unproject_then_project(self):
        from v2g.cameras import perspective_divide

        src, dst = look_cameras(3, cx_shift=1.5), look_cameras(3, cx_shift=-0.5)[[1, 2, 0]]
        g = torch.Generator().manual_seed(0)
        uv = torch.rand(3, 20, 2, generator=g, dtype=torch.float64) * 30
        d = 2.0 + torch.rand(3, 20, generator=g, dtype=torch.float64)
        m, b = src.pair_projection(dst)
        hom = torch.cat([uv, torch.ones_like(uv[..., :1])], -1)
        via_matrix, _, _ = perspective_divide(d[..., None] * hom @ m.transpose(1, 2) + b[:, None])
        via_points, _ = dst.project(src.unproject(uv, d))
        assert torch.allclose(via_matrix, via_points, atol=1e-9)

    def test_one_z_rule_for_cameras_eval_flow_and_warps(self):
        from v2g.cameras import MIN_DEPTH
        from v2g.eval import project_points

        K = torch.tensor([[10.0, 0, 2], [0, 10.0, 2], [0, 0, 1]], dtype=torch.float64)
        cams = v2g.Cameras(K, torch.eye(4, dtype=torch.float64), 4, 4)
        pts = torch.tensor(
            [[0.0, 0.0, 0.5 * MIN_DEPTH], [0.0, 0.0, 2 * MIN_DEPTH], [0.0, 0.0, -1.0]], dtype=torch.float64
        )
        uv_c, z_c = cams.project(pts)
        uv_e, z_e = project_points(pts, K[None], cams.w2c)
        assert torch.equal(z_c, z_e) and torch.isfinite(uv_c).all()
        assert torch.isnan(uv_e[0, [0, 2]]).all() and torch.allclose(uv_e[0, 1], uv_c[0, 1])
        # the flow: a source pixel that lands at z <= MIN_DEPTH in the target is invalid
        w2c = torch.eye(4, dtype=torch.float64)
        w2c[2, 3] = (
            0.5 * MIN_DEPTH - 1.0
        )  # target camera 1 - dz in front of the source: depth 1 lands at z = dz
        _, flow_valid = v2g.geometry_induced_flow(
            torch.ones(1, 1, 4, 4, dtype=torch.float64), cams, v2g.Cameras(K, w2c, 4, 4)
        )
        assert not bool(flow_valid.any())
