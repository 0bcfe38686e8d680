"""v2g.eval.projection: projection, bilinear sampling at continuous coordinates, back-projection."""

from __future__ import annotations

import pytest
import torch
from eval_scene import intrinsics, look_at, pixel_centre_points, plane_depth

from v2g.errors import ShapeError
from v2g.eval import backproject_points, inside_image, project_points, sample_bilinear


class TestProjectPoints:
    def test_known_answer(self):
        K = intrinsics(100.0, 120.0, 32.0, 24.0)[None]
        w2c = torch.eye(4, dtype=torch.float64)[None]
        w2c[0, :3, 3] = torch.tensor([0.5, 0.0, 1.0])  # camera at world (-0.5, 0, -1)
        uv, z = project_points(torch.tensor([[0.0, 0.6, 2.0]], dtype=torch.float64), K, w2c)
        # X_cam = (0.5, 0.6, 3): u = 100 * 0.5 / 3 + 32, v = 120 * 0.6 / 3 + 24
        assert z.tolist() == [[3.0]]
        assert torch.allclose(uv, torch.tensor([[[32.0 + 50.0 / 3.0, 48.0]]], dtype=torch.float64))

    def test_per_view_points_and_behind_camera(self):
        K = intrinsics(10.0, 10.0, 5.0, 5.0).expand(2, 3, 3)
        w2c = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
        pts = torch.tensor([[[0.0, 0.0, 1.0]], [[0.0, 0.0, -1.0]]], dtype=torch.float64)
        uv, z = project_points(pts, K, w2c)
        assert z.tolist() == [[1.0], [-1.0]]
        assert uv.shape == (2, 1, 2)

    def test_zero_depth_gives_nan(self):
        uv, z = project_points(torch.zeros(1, 3), torch.eye(3)[None], torch.eye(4)[None])
        assert torch.isnan(uv).all() and z.item() == 0.0

    @pytest.mark.parametrize(
        "K, w2c, match",
        [
            (torch.eye(3), torch.eye(4)[None], r"K must have shape \(V, 3, 3\)"),
            (torch.eye(3)[None], torch.eye(3)[None], r"w2c must have shape \(V, 4, 4\)"),
            (torch.eye(3).expand(2, 3, 3), torch.eye(4)[None], "same number of views"),
        ],
    )
    def test_bad_cameras(self, K, w2c, match):
        with pytest.raises(ShapeError, match=match):
            project_points(torch.zeros(1, 3), K, w2c)

    def test_bad_points(self):
        with pytest.raises(ShapeError, match=r"points must have shape \(N, 3\)"):
            project_points(torch.zeros(2, 1, 3), torch.eye(3)[None], torch.eye(4)[None])


class TestSampleBilinear:
    def test_pixel_centres_return_pixels(self):
        maps = torch.arange(12.0).view(1, 1, 3, 4)
        uv = torch.tensor([[[0.5, 0.5], [3.5, 2.5], [1.5, 1.5]]])
        assert torch.allclose(sample_bilinear(maps, uv), torch.tensor([[[0.0, 11.0, 5.0]]]), atol=1e-6)

    def test_between_centres_interpolates(self):
        maps = torch.tensor([[[[0.0, 1.0], [2.0, 3.0]]]])
        # (1.0, 1.0) is the midpoint of the four centres; (1.25, 0.5) is a quarter of the way from pixel 0 to
        # 1.
        out = sample_bilinear(maps, torch.tensor([[[1.0, 1.0], [0.75, 0.5]]]))
        assert torch.allclose(out, torch.tensor([[[1.5, 0.25]]]))

    def test_outer_half_pixel_clamps_to_border(self):
        maps = torch.tensor([[[[4.0, 8.0]]]])
        out = sample_bilinear(maps, torch.tensor([[[0.1, 0.2], [1.9, 0.9]]]))
        assert torch.allclose(out, torch.tensor([[[4.0, 8.0]]]))

    def test_nan_coordinates_stay_nan(self):
        out = sample_bilinear(torch.ones(1, 1, 2, 2), torch.tensor([[[float("nan"), 0.5]]]))
        assert torch.isnan(out).all()

    def test_shapes(self):
        with pytest.raises(ShapeError, match=r"maps must have shape \(V, C, H, W\)"):
            sample_bilinear(torch.ones(2, 2), torch.zeros(1, 1, 2))
        with pytest.raises(ShapeError, match=r"uv must have shape \(V=1, N, 2\)"):
            sample_bilinear(torch.ones(1, 1, 2, 2), torch.zeros(2, 1, 2))


def test_inside_image():
    uv = torch.tensor([[0.0, 0.0], [3.999, 1.999], [4.0, 1.0], [-0.001, 1.0], [float("nan"), 1.0]])
    assert inside_image(uv, 2, 4).tolist() == [True, True, False, False, False]


class TestBackproject:
    def test_inverse_of_projection(self):
        torch.manual_seed(0)
        K = intrinsics(80.0, 70.0, 33.0, 21.0)[None]
        w2c = look_at([0.3, -0.2, -2.0], [0.0, 0.0, 1.0])[None]
        pts = torch.randn(10, 3, dtype=torch.float64) * 0.3 + torch.tensor(
            [0.0, 0.0, 1.0], dtype=torch.float64
        )
        uv, z = project_points(pts, K, w2c)
        assert torch.allclose(backproject_points(uv, z, K, w2c)[0], pts, atol=1e-12)

    def test_pixel_centre_convention_against_analytic_plane(self):
        # A tilted plane's depth at pixel centres: lifting (j + 0.5, i + 0.5) must land on the plane.
        K = intrinsics(40.0, 40.0, 16.0, 12.0)
        w2c = look_at([0.2, 0.1, -1.5], [0.0, 0.0, 1.0])
        normal, offset = [0.3, -0.2, 1.0], 1.0
        depth = plane_depth(K, w2c, normal, offset, 24, 32)
        uv = torch.tensor(
            [[[j + 0.5, i + 0.5] for i in range(0, 24, 5) for j in range(0, 32, 7)]], dtype=torch.float64
        )
        d = torch.stack([depth[0, 0, int(v), int(u)] for u, v in uv[0]])[None]
        world = backproject_points(uv, d, K[None], w2c[None])[0]
        assert torch.allclose(
            world @ torch.tensor(normal, dtype=torch.float64),
            torch.full((len(d[0]),), offset, dtype=torch.float64),
            atol=1e-10,
        )
        pts, uv_ref = pixel_centre_points(K, w2c, depth, [(3, 4), (20, 30)])
        uv_p, _ = project_points(pts, K[None], w2c[None])
        assert torch.allclose(uv_p[0], uv_ref, atol=1e-10)

    def test_shape_errors(self):
        with pytest.raises(ShapeError, match=r"depth must have shape \(1, 2\)"):
            backproject_points(
                torch.zeros(1, 2, 2), torch.zeros(1, 3), torch.eye(3)[None], torch.eye(4)[None]
            )
        with pytest.raises(ShapeError, match=r"uv must have shape \(V=1, N, 2\)"):
            backproject_points(
                torch.zeros(1, 2, 3), torch.zeros(1, 2), torch.eye(3)[None], torch.eye(4)[None]
            )
