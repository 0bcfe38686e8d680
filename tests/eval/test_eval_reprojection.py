"""SfM-track reprojection error on an analytic two-camera plane scene, summaries, colour scale, heat maps."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from eval_scene import intrinsics, look_at, pixel_centre_points, plane_depth

from v2g.errors import ConfigError, ShapeError
from v2g.eval import (
    ReprojectionErrors,
    project_points,
    reprojection_heatmap,
    reprojection_summary,
    save_png,
    shared_error_scale,
    track_reprojection_error,
)

H, W = 24, 32
NORMAL, OFFSET = [0.2, -0.3, 1.0], 1.2


@pytest.fixture(scope="module")
def scene():
    K_a, K_b = intrinsics(40.0, 42.0, 16.0, 12.0), intrinsics(38.0, 38.0, 15.5, 12.5)
    w2c_a = look_at([0.0, 0.0, -1.5], [0.0, 0.0, 1.0])
    w2c_b = look_at([0.5, -0.2, -1.3], [0.1, 0.0, 1.2])
    depth_a = plane_depth(K_a, w2c_a, NORMAL, OFFSET, H, W)
    pixels = [(i, j) for i in range(1, H, 4) for j in range(2, W, 5)]
    pts, uv_a = pixel_centre_points(K_a, w2c_a, depth_a, pixels)
    uv_b = project_points(pts, K_b[None], w2c_b[None])[0][0]
    return dict(K_a=K_a, K_b=K_b, w2c_a=w2c_a, w2c_b=w2c_b, depth_a=depth_a, uv_a=uv_a, uv_b=uv_b)


def _err(s, depth, **kw):
    return track_reprojection_error(
        s["uv_a"], s["uv_b"], depth, s["K_a"], s["w2c_a"], s["K_b"], s["w2c_b"], **kw
    )


class TestTrackReprojectionError:
    def test_perfect_depth_gives_zero(self, scene):
        r = _err(scene, scene["depth_a"])
        assert r.valid.all() and r.error.max().item() < 1e-9
        assert torch.allclose(r.uv_pred, scene["uv_b"], atol=1e-9)

    def test_perfect_constant_depth_off_pixel_centres(self):
        # Fronto-parallel plane: the depth map is constant, so bilinear sampling is exact anywhere.
        K, w2c_a = intrinsics(50.0, 50.0, 16.0, 12.0), torch.eye(4, dtype=torch.float64)
        w2c_b = look_at([0.3, 0.1, 0.2], [0.0, 0.0, 2.0])
        depth = torch.full((1, 1, H, W), 2.0, dtype=torch.float64)
        uv_a = torch.tensor([[3.3, 4.7], [20.1, 11.9], [0.2, 23.8]], dtype=torch.float64)
        pts = torch.cat([(uv_a - torch.tensor([16.0, 12.0])) / 50.0 * 2.0, torch.full((3, 1), 2.0)], dim=1)
        uv_b = project_points(pts.to(torch.float64), K[None], w2c_b[None])[0][0]
        r = track_reprojection_error(uv_a, uv_b, depth, K, w2c_a, K, w2c_b)
        assert r.valid.all() and r.error.max().item() < 1e-9

    def test_scaled_depth_known_answer(self):
        # Pure x-translation by baseline b, constant depth d: u_b = u_a - fx b / d. Depth s d gives an error
        # fx b |1/d - 1/(s d)|, the same for every track.
        fx, b, d, s = 50.0, 0.2, 2.0, 1.25
        K = intrinsics(fx, fx, 16.0, 12.0)
        w2c_a = torch.eye(4, dtype=torch.float64)
        w2c_b = torch.eye(4, dtype=torch.float64)
        w2c_b[0, 3] = -b
        uv_a = torch.tensor([[10.5, 5.5], [20.25, 17.0]], dtype=torch.float64)
        uv_b = uv_a - torch.tensor([fx * b / d, 0.0], dtype=torch.float64)
        depth = torch.full((1, 1, H, W), s * d, dtype=torch.float64)
        r = track_reprojection_error(uv_a, uv_b, depth, K, w2c_a, K, w2c_b)
        expected = fx * b * abs(1 / d - 1 / (s * d))
        assert torch.allclose(r.error, torch.full((2,), expected, dtype=torch.float64), atol=1e-12)

    def test_validity(self, scene):
        depth = scene["depth_a"].clone()
        alpha = torch.ones_like(depth)
        i0, j0 = int(scene["uv_a"][0, 1]), int(scene["uv_a"][0, 0])
        i1, j1 = int(scene["uv_a"][1, 1]), int(scene["uv_a"][1, 0])
        depth[0, 0, i0, j0] = 0.0  # no depth at track 0
        alpha[0, 0, i1, j1] = 0.05  # not above the opacity threshold at track 1
        r = _err(scene, depth, alpha_src=alpha)
        assert r.valid.tolist()[:3] == [False, False, True] and r.valid[2:].all()
        assert math.isnan(r.error[0].item())
        # Depth that puts the point behind the target camera: invalid too.
        far = torch.full_like(depth, -1.0)
        assert not _err(scene, far).valid.any()

    def test_shape_errors(self, scene):
        s = scene
        with pytest.raises(ShapeError, match="must list the same tracks"):
            track_reprojection_error(
                s["uv_a"][:2], s["uv_b"], s["depth_a"], s["K_a"], s["w2c_a"], s["K_b"], s["w2c_b"]
            )
        with pytest.raises(ShapeError, match=r"depth_src must be \(1, 1, H, W\)"):
            track_reprojection_error(
                s["uv_a"], s["uv_b"], s["depth_a"][0], s["K_a"], s["w2c_a"], s["K_b"], s["w2c_b"]
            )
        with pytest.raises(ShapeError, match=r"K_src must be \(3, 3\)"):
            track_reprojection_error(
                s["uv_a"], s["uv_b"], s["depth_a"], s["w2c_a"], s["w2c_a"], s["K_b"], s["w2c_b"]
            )
        with pytest.raises(ShapeError, match=r"uv_src must be \(N, 2\)"):
            track_reprojection_error(
                s["uv_a"][0], s["uv_b"], s["depth_a"], s["K_a"], s["w2c_a"], s["K_b"], s["w2c_b"]
            )
        with pytest.raises(ShapeError, match="alpha_src must have the shape"):
            _err(s, s["depth_a"], alpha_src=torch.ones(1, 1, 2, 2))


def _errors(values, valid=None):
    e = torch.tensor(values, dtype=torch.float64)
    v = torch.ones_like(e, dtype=torch.bool) if valid is None else torch.tensor(valid)
    return ReprojectionErrors(
        error=torch.where(v, e, torch.nan), valid=v, uv_pred=torch.zeros(len(values), 2)
    )


def test_summary_hand_computed():
    out = reprojection_summary(_errors([1.0, 2.0, 3.0, 100.0], [True, True, True, False]))
    assert out["mean"] == 2.0 and out["median"] == 2.0 and out["num_valid"] == 3 and out["num_tracks"] == 4
    assert out["rmse"] == pytest.approx(math.sqrt(14 / 3)) and out["p90"] == pytest.approx(2.8)
    empty = reprojection_summary(_errors([1.0], [False]))
    assert math.isnan(empty["mean"]) and empty["num_valid"] == 0


def test_shared_error_scale():
    a, b = _errors([1.0, 2.0, 3.0]), _errors([4.0, 5.0, 50.0], [True, True, False])
    assert shared_error_scale([a, b], percentile=100) == 5.0  # invalid 50 ignored; max over both methods
    assert shared_error_scale([a, b], percentile=50) == 3.0
    assert shared_error_scale([_errors([0.0])]) == 1.0 and shared_error_scale([]) == 1.0
    with pytest.raises(ConfigError, match=r"percentile must be in \(0, 100\]"):
        shared_error_scale([a], percentile=0)


class TestHeatmap:
    def test_colours_follow_the_shared_scale(self, tmp_path):
        uv = torch.tensor([[4.5, 4.5], [20.5, 10.5], [28.5, 20.5]], dtype=torch.float64)
        err = torch.tensor([0.0, 5.0, 50.0], dtype=torch.float64)
        img = reprojection_heatmap(
            uv, err, torch.tensor([True, True, False]), vmax=10.0, size=(H, W), radius=1
        )
        assert img.shape == (H, W + 56, 3) and img.dtype == np.uint8
        cmap = cv2.applyColorMap(np.array([[0], [128], [255]], dtype=np.uint8), cv2.COLORMAP_TURBO)[
            :, 0, ::-1
        ]
        assert img[4, 4].tolist() == cmap[0].tolist()  # error 0 -> bottom of the map
        assert img[10, 20].tolist() == cmap[1].tolist()  # 5 / 10 -> middle
        assert img[20, 28].tolist() == [40, 40, 40]  # invalid: not drawn
        # The same error on another method's map with the same vmax gets the same colour; clipped above vmax.
        other = reprojection_heatmap(
            uv[:1],
            torch.tensor([25.0]),
            torch.tensor([True]),
            vmax=10.0,
            size=(H, W),
            radius=1,
            colorbar=False,
        )
        assert other.shape == (H, W, 3) and other[4, 4].tolist() == cmap[2].tolist()
        path = tmp_path / "maps" / "a.png"
        save_png(path, img)
        back = cv2.imread(str(path))[:, :, ::-1]
        assert np.array_equal(back, img)

    def test_background_image(self):
        image = torch.ones(3, H, W)
        out = reprojection_heatmap(
            torch.zeros(0, 2),
            torch.zeros(0),
            torch.zeros(0, dtype=torch.bool),
            vmax=1.0,
            image=image,
            colorbar=False,
        )
        assert out.shape == (H, W, 3) and int(out[0, 0, 0]) == 40 + int(0.5 * 255)

    def test_errors(self):
        uv, e, v = torch.zeros(1, 2), torch.zeros(1), torch.ones(1, dtype=torch.bool)
        with pytest.raises(ConfigError, match="vmax must be a finite value > 0"):
            reprojection_heatmap(uv, e, v, vmax=0.0, size=(4, 4))
        with pytest.raises(ConfigError, match="needs image"):
            reprojection_heatmap(uv, e, v, vmax=1.0)
        with pytest.raises(ShapeError, match=r"image must be \(3, H, W\)"):
            reprojection_heatmap(uv, e, v, vmax=1.0, image=torch.ones(H, W, 3))
        with pytest.raises(ShapeError, match="error and valid must be"):
            reprojection_heatmap(uv, torch.zeros(2), v, vmax=1.0, size=(4, 4))
        with pytest.raises(ShapeError, match=r"rgb must be an \(H, W, 3\) uint8 array"):
            save_png("/tmp/never.png", np.zeros((4, 4), dtype=np.uint8))
