"""T&T F-score: voxel down-sampling, nearest neighbours, P/R/F known answers, ICP and TSDF (open3d)."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import torch
from eval_scene import intrinsics, look_at, plane_depth
from hypothesis import given, settings
from hypothesis import strategies as st

from v2g.errors import ConfigError, MissingDependencyError, ShapeError
from v2g.eval import (
    crop_to_box,
    fuse_tsdf,
    import_open3d,
    nearest_neighbor_distance,
    open3d_intrinsic,
    precision_recall_fscore,
    project_points,
    refine_alignment,
    surface_fscore,
    tnt_fscore,
    transform_points,
    voxel_downsample,
)

D64 = torch.float64


def _open3d_or_skip():
    try:
        return import_open3d()
    except MissingDependencyError as exc:
        pytest.skip(f"open3d (the eval extra) is not installed: {exc}")


def _surface_cloud(n: int = 1500, seed: int = 0) -> torch.Tensor:
    """Points on three orthogonal unit squares (a corner): enough structure for ICP to lock onto."""
    g = torch.Generator().manual_seed(seed)
    uv = torch.rand(n, 2, generator=g, dtype=D64)
    zeros = torch.zeros(n // 3, dtype=D64)
    k = n // 3
    faces = [
        torch.stack([uv[:k, 0], uv[:k, 1], zeros], 1),
        torch.stack([uv[k : 2 * k, 0], zeros, uv[k : 2 * k, 1]], 1),
        torch.stack([zeros, uv[2 * k : 3 * k, 0], uv[2 * k : 3 * k, 1]], 1),
    ]
    return torch.cat(faces)


class TestVoxelDownsample:
    def test_centroids_hand_computed(self):
        # voxel 1, origin = min - 0.5 = (-0.5, -0.5, -0.5): x in [-0.5, 0.5) is voxel 0, [0.5, 1.5) voxel 1.
        pts = torch.tensor([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.2, 0.2]], dtype=D64)
        out = voxel_downsample(pts, 1.0)
        expected = torch.tensor([[0.2, 0.2 / 3, 0.2 / 3], [1.0, 0.0, 0.0]], dtype=D64)
        assert torch.allclose(out, expected)

    def test_matches_open3d(self):
        o3d = _open3d_or_skip()
        pts = torch.rand(2000, 3, generator=torch.Generator().manual_seed(3), dtype=D64) * 2 - 0.3
        ours = voxel_downsample(pts, 0.1).numpy()
        theirs = np.asarray(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.numpy())).voxel_down_sample(0.1).points
        )
        assert ours.shape == theirs.shape
        key = lambda a: a[np.lexsort(a.T[::-1])]
        assert np.allclose(key(ours), key(theirs), atol=1e-12)

    def test_errors_and_empty(self):
        with pytest.raises(ConfigError, match="voxel_size must be > 0"):
            voxel_downsample(torch.zeros(1, 3), 0.0)
        with pytest.raises(ShapeError, match=r"points must be an \(N, 3\) point cloud"):
            voxel_downsample(torch.zeros(3), 1.0)
        assert voxel_downsample(torch.zeros(0, 3), 1.0).shape == (0, 3)


class TestNearestNeighbour:
    def test_against_loop(self):
        g = torch.Generator().manual_seed(0)
        q, r = torch.randn(37, 3, generator=g, dtype=D64), torch.randn(23, 3, generator=g, dtype=D64)
        slow = torch.tensor([min(float((qi - rj).norm()) for rj in r) for qi in q], dtype=D64)
        assert torch.allclose(nearest_neighbor_distance(q, r, backend="torch", chunk=5), slow, atol=1e-10)

    @pytest.mark.parametrize("radius, budget", [(0.3, 1 << 22), (0.05, 1 << 22), (2.0, 1 << 22), (0.4, 500)])
    def test_grid_search_below_max_distance(self, radius, budget):
        from v2g.eval.fscore import _grid_nearest

        g = torch.Generator().manual_seed(2)
        q = torch.rand(400, 3, generator=g, dtype=D64) * 2 - 0.5  # partly outside the reference's box
        r = torch.rand(300, 3, generator=g, dtype=D64)
        exact = nearest_neighbor_distance(q, r, backend="torch")
        expected = torch.where(exact < radius, exact, torch.full_like(exact, math.inf))
        fast = _grid_nearest(q, r, radius, budget=budget)
        assert torch.equal(torch.isinf(fast), torch.isinf(expected))
        assert torch.allclose(fast[torch.isfinite(fast)], expected[torch.isfinite(expected)], atol=1e-12)
        public = nearest_neighbor_distance(q, r, max_distance=radius, backend="torch")
        assert torch.equal(torch.isinf(public), torch.isinf(expected))

    def test_open3d_backend_agrees(self):
        _open3d_or_skip()
        g = torch.Generator().manual_seed(1)
        q, r = torch.randn(300, 3, generator=g, dtype=D64), torch.randn(200, 3, generator=g, dtype=D64)
        a = nearest_neighbor_distance(q, r, backend="open3d")
        assert torch.allclose(a, nearest_neighbor_distance(q, r, backend="torch"), atol=1e-10)

    def test_errors(self):
        with pytest.raises(ShapeError, match="reference cloud needs at least one point"):
            nearest_neighbor_distance(torch.zeros(2, 3), torch.zeros(0, 3))
        with pytest.raises(ConfigError, match="max_distance must be > 0"):
            nearest_neighbor_distance(torch.zeros(2, 3), torch.zeros(1, 3), max_distance=0.0)
        with pytest.raises(ConfigError, match="backend must be"):
            nearest_neighbor_distance(torch.zeros(2, 3), torch.zeros(1, 3), backend="kd")  # type: ignore[arg-type]


class TestPrecisionRecall:
    def test_identical_sets(self):
        pts = _surface_cloud(600)
        r = precision_recall_fscore(pts, pts, tau=0.05)
        assert (r.precision, r.recall, r.fscore) == (1.0, 1.0, 1.0)

    def test_shift_beyond_tau_gives_zero(self):
        pts = torch.tensor([[float(i), 0.0, 0.0] for i in range(10)], dtype=D64)
        r = precision_recall_fscore(
            pts + torch.tensor([0.0, 0.0, 0.3], dtype=D64), pts, tau=0.25, voxel_size=0
        )
        assert (r.precision, r.recall, r.fscore) == (0.0, 0.0, 0.0)

    def test_partial_hand_computed_and_strict_threshold(self):
        gt = torch.tensor([[float(i), 0.0, 0.0] for i in range(10)], dtype=D64)
        pred = torch.cat([gt[:5], torch.tensor([[0.0, 0.25, 0.0], [0.0, 0.5, 0.0]], dtype=D64)])
        # pred: 5 exact points, one at exactly tau = 0.25 (does not count: strict <), one far -> P = 5 / 7.
        # gt: points 0..4 are matched -> R = 0.5.
        r = precision_recall_fscore(pred, gt, tau=0.25, voxel_size=0)
        assert r.precision == pytest.approx(5 / 7) and r.recall == 0.5
        assert r.fscore == pytest.approx(2 * (5 / 7) * 0.5 / (5 / 7 + 0.5))
        assert (r.num_pred, r.num_gt) == (7, 10)

    def test_default_voxel_is_half_tau(self):
        gt = torch.tensor([[0.0, 0.0, 0.0]], dtype=D64)
        pred = torch.tensor([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]], dtype=D64)
        assert precision_recall_fscore(pred, gt, tau=0.1).num_pred == 1  # all in one 0.05 voxel
        assert precision_recall_fscore(pred, gt, tau=0.1, voxel_size=0).num_pred == 3

    def test_empty_prediction(self):
        r = precision_recall_fscore(torch.zeros(0, 3), torch.zeros(1, 3), tau=1.0)
        assert (r.precision, r.recall, r.fscore, r.num_pred) == (0.0, 0.0, 0.0, 0)

    def test_errors(self):
        with pytest.raises(ConfigError, match="tau must be > 0"):
            precision_recall_fscore(torch.zeros(1, 3), torch.zeros(1, 3), tau=0.0)
        with pytest.raises(ConfigError, match="voxel_size must be >= 0"):
            precision_recall_fscore(torch.zeros(1, 3), torch.zeros(1, 3), tau=1.0, voxel_size=-1)

    @settings(max_examples=15, deadline=None)
    @given(st.integers(0, 2**31 - 1), st.floats(0.02, 0.3))
    def test_order_invariance_and_bounds(self, seed, tau):
        g = torch.Generator().manual_seed(seed)
        gt = torch.rand(80, 3, generator=g, dtype=D64)
        pred = gt[:60] + 0.05 * torch.randn(60, 3, generator=g, dtype=D64)
        a = precision_recall_fscore(pred, gt, tau, backend="torch")
        b = precision_recall_fscore(pred[torch.randperm(60, generator=g)], gt.flip(0), tau, backend="torch")
        assert (a.precision, a.recall, a.fscore) == pytest.approx(
            (b.precision, b.recall, b.fscore), abs=1e-12
        )
        assert 0 <= a.fscore <= max(a.precision, a.recall) <= 1
        assert min(a.precision, a.recall) <= a.fscore or a.fscore == 0


def test_crop_and_transform():
    pts = torch.tensor([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 0.5, 0.5]], dtype=D64)
    assert crop_to_box(pts, (0, 0, 0), (1, 1, 1)).tolist() == [[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    T[:3, :3] *= 2.0
    assert transform_points(pts[:1] + 1, T).tolist() == [[3.0, 4.0, 5.0]]
    with pytest.raises(ShapeError, match=r"transform must be \(4, 4\)"):
        transform_points(pts, np.eye(3))


def test_missing_open3d_is_reported(monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)  # makes `import open3d` raise ImportError
    with pytest.raises(MissingDependencyError, match="needs open3d.*pip install open3d-cpu"):
        import_open3d()
    with pytest.raises(MissingDependencyError, match="needs open3d"):
        tnt_fscore(torch.zeros(2, 3), torch.zeros(2, 3), tau=0.1)
    # Without ICP everything else still runs on torch alone.
    assert tnt_fscore(torch.zeros(2, 3), torch.zeros(2, 3), tau=0.1, icp=False).fscore == 1.0
    with pytest.raises(MissingDependencyError, match="needs open3d"):
        fuse_tsdf(torch.ones(1, 1, 4, 4), torch.eye(3)[None], torch.eye(4)[None], voxel_length=0.1)


class TestICP:
    def test_refinement_recovers_small_misalignment(self):
        _open3d_or_skip()
        gt = _surface_cloud(1500)
        tau = 0.02
        angle = math.radians(2.0)
        T = np.eye(4)
        T[:3, :3] = [[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]]
        T[:3, 3] = [0.03, -0.02, 0.025]
        pred = transform_points(gt, T)
        before = tnt_fscore(pred, gt, tau, icp=False)
        after = tnt_fscore(pred, gt, tau)
        assert before.fscore < 0.5 and after.fscore > 0.99
        assert np.allclose(after.transform @ T, np.eye(4), atol=1e-3)
        rigid = refine_alignment(pred, gt, tau, with_scaling=False)
        assert np.allclose(rigid[:3, :3] @ rigid[:3, :3].T, np.eye(3), atol=1e-9)  # no scale

    def test_crop_box_and_tau_error(self):
        _open3d_or_skip()
        gt = _surface_cloud(600)
        r = tnt_fscore(gt, gt, 0.05, crop_box=((0, 0, 0), (0.5, 0.5, 0.5)))
        assert r.fscore == 1.0 and r.num_gt < 600
        with pytest.raises(ConfigError, match="leaves no reference point"):
            tnt_fscore(gt, gt, 0.05, icp=False, crop_box=((5, 5, 5), (6, 6, 6)))
        with pytest.raises(ConfigError, match="tau must be > 0"):
            refine_alignment(gt, gt, 0.0)


class TestTSDF:
    def test_open3d_intrinsic_half_pixel(self):
        o3d = _open3d_or_skip()
        K = intrinsics(30.0, 32.0, 8.0, 6.0)
        depth = o3d.t.geometry.Image(o3d.core.Tensor(np.full((12, 16), 2.0, dtype=np.float32)))
        cloud = o3d.t.geometry.PointCloud.create_from_depth_image(
            depth, o3d.core.Tensor(open3d_intrinsic(K)), o3d.core.Tensor(np.eye(4)), 1.0, 10.0
        )
        pts = cloud.point.positions.numpy()
        # Our convention: pixel (i, j) lifts through (j + 0.5, i + 0.5); compare as sorted sets.
        jj, ii = np.meshgrid(np.arange(16), np.arange(12))
        x = (jj.ravel() + 0.5 - 8.0) / 30.0 * 2.0
        y = (ii.ravel() + 0.5 - 6.0) / 32.0 * 2.0
        ours = np.stack([x, y], 1)
        key = lambda a: a[np.lexsort(a.T[::-1])]
        assert np.allclose(key(pts[:, :2]), key(ours), atol=1e-6)
        with pytest.raises(ConfigError, match="no skew"):
            open3d_intrinsic(torch.tensor([[30.0, 1.0, 8.0], [0.0, 32.0, 6.0], [0.0, 0.0, 1.0]]))
        with pytest.raises(ShapeError, match=r"K must be \(3, 3\)"):
            open3d_intrinsic(torch.eye(3)[None])

    def test_fused_tilted_plane_lies_on_plane_and_scores(self):
        _open3d_or_skip()
        normal, offset = [0.15, -0.1, 1.0], 1.0
        K = intrinsics(48.0, 48.0, 24.0, 18.0)
        w2cs = [look_at(c, [0.0, 0.0, 1.0]) for c in ([0.0, 0.0, -1.0], [0.3, 0.0, -0.9], [-0.2, 0.2, -1.0])]
        depth = torch.cat([plane_depth(K, T, normal, offset, 36, 48) for T in w2cs]).float()
        Ks, w2c = K.expand(3, 3, 3), torch.stack(w2cs)
        alpha = torch.ones_like(depth)
        alpha[:, :, :, :8] = 0.0  # a masked stripe must not be fused
        box = (
            (-0.4, -0.3, 0.85),
            (0.4, 0.3, 1.15),
        )  # the cameras see more than this: fuse and score inside it
        pts = fuse_tsdf(depth, Ks, w2c, voxel_length=0.01, alpha=alpha, bounds=box)
        n = torch.tensor(normal, dtype=D64)
        dist = (pts @ n - offset).abs() / n.norm()
        # open3d samples the depth at the nearest pixel (4 cm wide at 2 m here): points sit within a voxel.
        assert pts.shape[0] > 2000 and dist.median().item() < 0.002 and dist.max().item() < 0.01
        # Small tiles give the same surface as one big tile (one lattice, no seams, no doubles): compare
        # inside a smaller box (open3d's float32 TSDF moves points by ~1e-6, which decides the crop edge).
        small = fuse_tsdf(depth, Ks, w2c, voxel_length=0.01, alpha=alpha, bounds=box, tile_voxels=9)
        big = fuse_tsdf(depth, Ks, w2c, voxel_length=0.01, alpha=alpha, bounds=box, tile_voxels=200)
        inner = ((-0.38, -0.28, 0.85), (0.38, 0.28, 1.15))
        small, big = crop_to_box(small, *inner), crop_to_box(big, *inner)
        assert abs(small.shape[0] - big.shape[0]) <= 2  # overlaps owned once: no doubling (would be ~+50 %)
        assert nearest_neighbor_distance(small, big).max() < 1e-4
        assert nearest_neighbor_distance(big, small).max() < 1e-4
        # Default bounds (all valid depth) at a coarser voxel; a single view with the masked stripe.
        one = fuse_tsdf(depth[:1], Ks[:1], w2c[:1], voxel_length=0.04, alpha=alpha[:1])
        u = project_points(one, K[None], w2c[:1])[0][0, :, 0]
        assert one.shape[0] > 100 and u.min().item() > 7.0  # nothing from the masked columns 0..7
        assert fuse_tsdf(depth, Ks, w2c, voxel_length=0.01, alpha=torch.zeros_like(depth)).shape == (0, 3)
        # Reference: the plane sampled densely over the box.
        gx, gy = torch.meshgrid(
            torch.linspace(-0.4, 0.4, 120, dtype=D64), torch.linspace(-0.3, 0.3, 90, dtype=D64), indexing="xy"
        )
        gz = (offset - normal[0] * gx - normal[1] * gy) / normal[2]
        gt = torch.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1)
        r = surface_fscore(depth, Ks, w2c, gt, tau=0.02, alpha=alpha, icp=False, bounds=box, crop_box=box)
        assert r.precision > 0.99 and r.recall > 0.99
        shifted = surface_fscore(
            depth * 1.05, Ks, w2c, gt, tau=0.02, alpha=alpha, icp=False, bounds=box, crop_box=box
        )
        assert shifted.fscore < 0.1  # a 5 % depth error (about 10 cm) moves the surface off by more than tau

    def test_shape_errors(self):
        _open3d_or_skip()
        with pytest.raises(ShapeError, match=r"depth must be \(V, 1, H, W\)"):
            fuse_tsdf(torch.ones(1, 4, 4), torch.eye(3)[None], torch.eye(4)[None], voxel_length=0.1)
        with pytest.raises(ShapeError, match=r"K must be \(1, 3, 3\)"):
            fuse_tsdf(torch.ones(1, 1, 4, 4), torch.eye(3), torch.eye(4)[None], voxel_length=0.1)
        with pytest.raises(ShapeError, match="alpha must have the shape"):
            fuse_tsdf(
                torch.ones(1, 1, 4, 4),
                torch.eye(3)[None],
                torch.eye(4)[None],
                voxel_length=0.1,
                alpha=torch.ones(1, 1, 2, 2),
            )
        with pytest.raises(ConfigError, match="voxel_length must be > 0"):
            fuse_tsdf(torch.ones(1, 1, 4, 4), torch.eye(3)[None], torch.eye(4)[None], voxel_length=0.0)
        with pytest.raises(ConfigError, match=r"more than max_voxels=1e\+03\); pass bounds"):
            fuse_tsdf(
                torch.ones(1, 1, 4, 4),
                torch.eye(3)[None],
                torch.eye(4)[None],
                voxel_length=0.1,
                max_voxels=1e3,
            )
        with pytest.raises(ConfigError, match="tile_voxels must be >= 8"):
            fuse_tsdf(
                torch.ones(1, 1, 4, 4),
                torch.eye(3)[None],
                torch.eye(4)[None],
                voxel_length=0.1,
                tile_voxels=4,
            )
