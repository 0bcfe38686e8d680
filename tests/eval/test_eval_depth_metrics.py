"""Depth metrics of appendix C: hand-computed values, the opacity, intersection and 85 % rules, Geo. Avg."""

from __future__ import annotations

import math

import pytest
import torch
from eval_scene import intrinsics, look_at, pixel_centre_points, plane_depth
from hypothesis import given, settings
from hypothesis import strategies as st

from v2g.errors import ConfigError, ShapeError
from v2g.eval import (
    DEPTH_METRICS,
    DepthSamples,
    add_geo_avg,
    dense_depth_samples,
    depth_errors,
    geo_avg,
    intersect_valid,
    keep_nearest,
    pooled_depth_metrics,
    sample_sparse_depth,
)

D64 = torch.float64


def t(x):
    return torch.tensor(x, dtype=D64)


class TestDepthErrors:
    def test_hand_computed(self):
        m = depth_errors(t([1.0, 2.0, 4.0]), t([1.1, 1.8, 5.0]))
        # |d-p|/d = 0.1, 0.1, 0.25; (d-p)^2/d = 0.01, 0.02, 0.25; (d-p)^2 = 0.01, 0.04, 1
        assert m["abs_rel"] == pytest.approx(0.15)
        assert m["sq_rel"] == pytest.approx(0.28 / 3)
        assert m["rmse"] == pytest.approx(math.sqrt(0.35))
        logs = [math.log(1 / 1.1), math.log(2 / 1.8), math.log(4 / 5)]
        assert m["rmse_log"] == pytest.approx(math.sqrt(sum(v * v for v in logs) / 3))
        assert m["median_rel"] == pytest.approx(0.1)
        # ratios 1.1, 1.111, 1.25: the threshold is strict, so 1.25 fails delta1.
        assert m["delta1"] == pytest.approx(2 / 3)
        assert m["delta2"] == 1.0 and m["delta3"] == 1.0
        assert m["num_points"] == 3

    def test_even_median_averages_middle_values(self):
        assert depth_errors(t([1.0, 1.0]), t([1.1, 1.3]))["median_rel"] == pytest.approx(0.2)

    def test_deltas_thresholds(self):
        # ratios 1.3 (fails 1.25, passes 1.5625), 1.7 (passes only 1.953125), 2.0 (fails all)
        m = depth_errors(t([1.0, 1.0, 1.0]), t([1.3, 1.0 / 1.7, 2.0]))
        assert (m["delta1"], m["delta2"], m["delta3"]) == pytest.approx((0.0, 1 / 3, 2 / 3))

    def test_empty_gives_nan(self):
        m = depth_errors(t([]), t([]))
        assert all(math.isnan(m[k]) for k in DEPTH_METRICS) and m["num_points"] == 0

    def test_shape_error(self):
        with pytest.raises(ShapeError, match="matching 1-D tensors"):
            depth_errors(t([1.0, 2.0]), t([1.0]))

    @settings(max_examples=30, deadline=None)
    @given(st.lists(st.floats(0.1, 50.0), min_size=1, max_size=30), st.floats(0.5, 2.0), st.randoms())
    def test_scaled_perfect_prediction_and_order_invariance(self, depths, s, rnd):
        d = t(depths)
        m = depth_errors(d, d * s)
        assert m["abs_rel"] == pytest.approx(abs(s - 1), rel=1e-9, abs=1e-12)
        assert m["median_rel"] == pytest.approx(abs(s - 1), rel=1e-9, abs=1e-12)
        assert m["rmse_log"] == pytest.approx(abs(math.log(s)), rel=1e-9, abs=1e-12)
        assert m["delta1"] == (1.0 if max(s, 1 / s) < 1.25 else 0.0)
        perm = list(range(len(depths)))
        rnd.shuffle(perm)
        m2 = depth_errors(d[perm], (d * s)[perm])
        for k in DEPTH_METRICS:
            assert m2[k] == pytest.approx(m[k], rel=1e-12, abs=1e-15)


class TestKeepNearest:
    def test_85_percent_per_view(self):
        ref = torch.stack([torch.arange(20, 0, -1, dtype=D64), torch.arange(1, 21, dtype=D64)])
        valid = torch.ones(2, 20, dtype=torch.bool)
        valid[1, 10:] = False  # view 1: 10 valid points -> floor(8.5) = 8 kept
        kept = keep_nearest(ref, valid)
        assert kept[0].sum() == 17 and set(ref[0][kept[0]].tolist()) == set(range(1, 18))
        assert kept[1].sum() == 8 and set(ref[1][kept[1]].tolist()) == set(range(1, 9))

    def test_invalid_points_are_not_counted_even_if_near(self):
        ref = t([[0.1, 1.0, 2.0, 3.0]])
        valid = torch.tensor([[False, True, True, True]])
        assert keep_nearest(ref, valid, 2 / 3).tolist() == [[False, True, True, False]]

    def test_small_counts(self):
        assert keep_nearest(t([[5.0]]), torch.tensor([[True]])).tolist() == [[True]]  # at least one point
        assert keep_nearest(t([[5.0]]), torch.tensor([[False]])).tolist() == [[False]]

    def test_ties_are_stable(self):
        assert keep_nearest(t([[1.0, 1.0, 1.0, 1.0]]), torch.ones(1, 4, dtype=torch.bool), 0.5).tolist() == [
            [True, True, False, False]
        ]

    def test_errors(self):
        with pytest.raises(ConfigError, match=r"fraction must be in \(0, 1\]"):
            keep_nearest(t([[1.0]]), torch.tensor([[True]]), 0.0)
        with pytest.raises(ShapeError, match="share a"):
            keep_nearest(t([1.0]), torch.tensor([True]))


def _samples(ref, pred, valid):
    return DepthSamples(t(ref), t(pred), torch.tensor(valid))


class TestPooling:
    def test_intersection_rule(self):
        # Point 2 is invalid for B; A's huge error there must not count for A either.
        a = _samples([[1.0, 2.0, 4.0]], [[1.1, 2.0, 40.0]], [[True, True, True]])
        b = _samples([[1.0, 2.0, 4.0]], [[1.0, 2.2, 0.0]], [[True, True, False]])
        assert intersect_valid([a, b]).tolist() == [[True, True, False]]
        res = pooled_depth_metrics({"A": [a], "B": [b]}, keep_fraction=1.0)
        assert res["A"]["num_points"] == res["B"]["num_points"] == 2
        assert res["A"]["abs_rel"] == pytest.approx(0.05) and res["B"]["abs_rel"] == pytest.approx(0.05)
        alone = pooled_depth_metrics({"A": [a]}, keep_fraction=1.0)
        assert alone["A"]["abs_rel"] == pytest.approx((0.1 + 0 + 9.0) / 3)

    def test_85_percent_after_intersection_and_pooling_over_scenes(self):
        # Scene 0: 20 points, ref 1..20; prediction exact except points 18..20 (dropped by the 85 % rule).
        ref0 = [[float(i) for i in range(1, 21)]]
        pred0 = [[float(i) if i <= 17 else 100.0 for i in range(1, 21)]]
        s0 = _samples(ref0, pred0, [[True] * 20])
        # Scene 1: one point with 10 % error: kept (n = 1 keeps 1).
        s1 = _samples([[2.0]], [[2.2]], [[True]])
        res = pooled_depth_metrics({"m": [s0, s1]})
        assert res["m"]["num_points"] == 18
        assert res["m"]["abs_rel"] == pytest.approx(0.1 / 18)
        assert res["m"]["delta1"] == 1.0

    def test_different_points_rejected(self):
        a = _samples([[1.0, 2.0]], [[1.0, 2.0]], [[True, True]])
        b = _samples([[1.0, 3.0]], [[1.0, 2.0]], [[True, True]])
        with pytest.raises(ConfigError, match="same views and points"):
            intersect_valid([a, b])

    def test_errors(self):
        with pytest.raises(ConfigError, match="at least one method"):
            pooled_depth_metrics({})
        a = _samples([[1.0]], [[1.0]], [[True]])
        with pytest.raises(ConfigError, match="same scenes"):
            pooled_depth_metrics({"A": [a], "B": [a, a]})
        with pytest.raises(ConfigError, match="at least one method's samples"):
            intersect_valid([])
        with pytest.raises(ShapeError, match="share one"):
            DepthSamples(t([[1.0]]), t([[1.0, 2.0]]), torch.tensor([[True]]))

    @settings(max_examples=20, deadline=None)
    @given(st.integers(3, 25), st.randoms())
    def test_point_order_invariance(self, n, rnd):
        g = torch.Generator().manual_seed(rnd.randint(0, 2**31))
        ref = torch.rand(2, n, generator=g, dtype=D64) * 10 + 0.5
        pred = ref * (1 + 0.3 * torch.randn(2, n, generator=g, dtype=D64)).clamp(min=0.2)
        valid = torch.rand(2, n, generator=g) > 0.2
        perm = torch.randperm(n, generator=g)
        r1 = pooled_depth_metrics({"m": [DepthSamples(ref, pred, valid)]})["m"]
        r2 = pooled_depth_metrics({"m": [DepthSamples(ref[:, perm], pred[:, perm], valid[:, perm])]})["m"]
        for k in DEPTH_METRICS:
            assert (math.isnan(r1[k]) and math.isnan(r2[k])) or r1[k] == pytest.approx(r2[k], rel=1e-12)


class TestSampleSparseDepth:
    def setup_method(self):
        self.K = intrinsics(40.0, 40.0, 16.0, 12.0)
        self.w2c = look_at([0.2, 0.1, -1.5], [0.0, 0.0, 1.0])
        self.depth = plane_depth(self.K, self.w2c, [0.3, -0.2, 1.0], 1.0, 24, 32)

    def test_perfect_depth_at_pixel_centres_of_tilted_plane(self):
        pts, _ = pixel_centre_points(self.K, self.w2c, self.depth, [(0, 0), (5, 9), (23, 31), (12, 16)])
        s = sample_sparse_depth(pts, self.K[None], self.w2c[None], self.depth, torch.ones_like(self.depth))
        assert s.valid.all()
        assert torch.allclose(s.prediction, s.reference, rtol=1e-12)
        m = pooled_depth_metrics({"perfect": [s]}, keep_fraction=1.0)["perfect"]
        assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12) and m["delta1"] == 1.0

    def test_opacity_rule_uses_bilinear_alpha_strictly(self):
        depth = torch.full((1, 1, 4, 4), 2.0, dtype=D64)
        alpha = torch.zeros(1, 1, 4, 4, dtype=D64)
        alpha[..., 1] = 0.2  # column 1 (centre u = 1.5) = 0.2, the other columns 0
        alpha[0, 0, 0, 3] = 0.05  # exactly the threshold, at the centre (3.5, 0.5)
        K, w2c = intrinsics(4.0, 4.0, 2.0, 2.0)[None], torch.eye(4, dtype=D64)[None]
        # Bilinear alpha at v = 2: u = 1.5 -> 0.2, 0.8 -> 0.06, 0.7 -> 0.04, 1.75 -> 0.15, 2.2 -> 0.06, 2.3 ->
        # 0.04,
        # 2.6 -> 0 (between the centres of columns 2 and 3); then the exact-threshold pixel.
        uvs = [
            (1.5, 2.0),
            (0.8, 2.0),
            (0.7, 2.0),
            (1.75, 2.0),
            (2.2, 2.0),
            (2.3, 2.0),
            (2.6, 2.0),
            (3.5, 0.5),
        ]
        pts = t([[(u - 2.0) / 4.0 * 2.0, (v - 2.0) / 4.0 * 2.0, 2.0] for u, v in uvs])
        s = sample_sparse_depth(pts, K, w2c, depth, alpha)
        assert s.valid[0].tolist() == [True, True, False, True, True, False, False, False]
        assert sample_sparse_depth(pts, K, w2c, depth, None).valid.all()  # rule skipped on request

    def test_invalid_cases(self):
        depth = torch.full((1, 1, 4, 4), 2.0, dtype=D64)
        depth[0, 0, 0, 0] = float("nan")
        depth[0, 0, 3, 3] = -1.0
        K, w2c = intrinsics(4.0, 4.0, 2.0, 2.0)[None], torch.eye(4, dtype=D64)[None]
        uvs = [(0.5, 0.5), (3.5, 3.5), (1.5, 1.5), (9.0, 1.5)]  # NaN pixel, negative pixel, fine, off-image
        pts = [[(u - 2.0) / 4.0 * 2.0, (v - 2.0) / 4.0 * 2.0, 2.0] for u, v in uvs] + [
            [0.0, 0.0, -2.0]
        ]  # + behind
        s = sample_sparse_depth(t(pts), K, w2c, depth, torch.ones_like(depth))
        assert s.valid[0].tolist() == [False, False, True, False, False]
        assert math.isnan(s.reference[0, 3].item())  # off-image reference stays undefined
        vis = torch.tensor([[True, True, False, True, True]])
        assert not sample_sparse_depth(t(pts), K, w2c, depth, None, visible=vis).valid[0, 2]

    def test_shape_errors(self):
        K, w2c = torch.eye(3)[None], torch.eye(4)[None]
        with pytest.raises(ShapeError, match=r"sample_sparse_depth: expected depth of shape \(V, 1, H, W\)"):
            sample_sparse_depth(torch.zeros(1, 3), K, w2c, torch.ones(1, 4, 4), None)
        with pytest.raises(ShapeError, match="alpha must have"):
            sample_sparse_depth(torch.zeros(1, 3), K, w2c, torch.ones(1, 1, 4, 4), torch.ones(1, 1, 4, 3))
        with pytest.raises(ShapeError, match="K must have V=2 views"):
            sample_sparse_depth(torch.zeros(1, 3), K, w2c, torch.ones(2, 1, 4, 4), None)
        with pytest.raises(ShapeError, match=r"visible must have shape \(V, N\)"):
            sample_sparse_depth(
                torch.zeros(1, 3), K, w2c, torch.ones(1, 1, 4, 4), None, visible=torch.ones(2, 1)
            )


class TestDense:
    def test_zero_means_no_ground_truth(self):
        gt = t([[[[0.0, 2.0], [4.0, 1.0]]]])
        pred = t([[[[5.0, 2.2], [4.0, float("inf")]]]])
        alpha = t([[[[1.0, 1.0], [1.0, 1.0]]]])
        s = dense_depth_samples(gt, pred, alpha)
        assert s.valid.tolist() == [[False, True, True, False]]
        m = pooled_depth_metrics({"m": [s]}, keep_fraction=1.0)["m"]
        assert m["num_points"] == 2 and m["abs_rel"] == pytest.approx(0.05)

    def test_shape_mismatch(self):
        with pytest.raises(ShapeError, match="render at the ground-truth resolution"):
            dense_depth_samples(torch.ones(1, 1, 4, 4), torch.ones(1, 1, 2, 2), None)


_BASE = {"abs_rel": 0.2, "sq_rel": 0.1, "rmse": 1.0, "rmse_log": 0.4, "median_rel": 0.1,
         "delta1": 0.5, "delta2": 0.8, "delta3": 0.9}  # fmt: skip


class TestGeoAvg:
    def test_signs_per_direction(self):
        better = {"abs_rel": 0.1, "sq_rel": 0.05, "rmse": 0.5, "rmse_log": 0.2, "median_rel": 0.05,
                  "delta1": 0.75, "delta2": 1.0, "delta3": 0.99}  # fmt: skip
        g = geo_avg(better, _BASE)
        # lower-better: (b - m) / b = 0.5 each; higher-better: (m - b) / b = 0.5, 0.25, 0.1
        assert g.improvements["abs_rel"] == pytest.approx(0.5)
        assert g.improvements["delta1"] == pytest.approx(0.5)
        assert g.improvements["delta3"] == pytest.approx(0.1)
        assert g.value == pytest.approx((0.5 * 6 + 0.25 + 0.1) / 8)
        assert g.excluded == ()
        worse = {**_BASE, "abs_rel": 0.3, "delta1": 0.25}
        gw = geo_avg(worse, _BASE)
        assert gw.improvements["abs_rel"] == pytest.approx(-0.5) and gw.improvements[
            "delta1"
        ] == pytest.approx(-0.5)
        assert gw.value == pytest.approx(-1.0 / 8)
        assert geo_avg(_BASE, _BASE).value == 0.0

    def test_zero_baseline(self):
        base = {**_BASE, "sq_rel": 0.0, "delta1": 0.0}
        g = geo_avg({**_BASE, "sq_rel": 0.0, "delta1": 0.3}, base)
        assert g.improvements["sq_rel"] == 0.0  # 0 -> 0: no change
        assert math.isnan(g.improvements["delta1"]) and g.excluded == ("delta1",)
        assert g.value == 0.0  # the seven defined improvements are all 0

    def test_nan_metrics_excluded_and_all_undefined(self):
        nan = {k: math.nan for k in _BASE}
        g = geo_avg(nan, _BASE)
        assert math.isnan(g.value) and len(g.excluded) == 8

    def test_add_geo_avg(self):
        res = add_geo_avg({"base": _BASE, "m": {**_BASE, "abs_rel": 0.1}}, baseline="base")
        assert res["base"]["geo_avg"] == 0.0 and res["m"]["geo_avg"] == pytest.approx(0.5 / 8)
        with pytest.raises(ConfigError, match="baseline 'x' is not one of the methods"):
            add_geo_avg(res, baseline="x")

    def test_missing_metric(self):
        with pytest.raises(ConfigError, match="metric 'delta3' missing from metrics"):
            geo_avg({k: v for k, v in _BASE.items() if k != "delta3"}, _BASE)


def test_end_to_end_two_methods_on_analytic_scene():
    # Fronto-parallel plane z = 2 seen by two cameras (bilinear sampling of a constant map is exact): a
    # perfect
    # render and one 10 % too far. AbsRel 0 vs 0.1; Geo. Avg of perfect over scaled: 1 for the five error
    # metrics
    # (m = 0), 0 for the deltas (both 1) -> 5 / 8.
    from v2g.eval import track_visibility

    K = intrinsics(20.0, 20.0, 8.0, 6.0).expand(2, 3, 3)
    w2c = torch.eye(4, dtype=D64).repeat(2, 1, 1)
    w2c[1, 0, 3] = -0.1
    depth = torch.full((2, 1, 12, 16), 2.0, dtype=D64)
    alpha = torch.ones_like(depth)
    g = torch.Generator().manual_seed(0)
    pts = torch.cat(
        [torch.rand(40, 2, generator=g, dtype=D64) * 1.2 - 0.6, torch.full((40, 1), 2.0, dtype=D64)], 1
    )
    vis = track_visibility(torch.arange(40).repeat(2), torch.arange(2).repeat_interleave(40), 40, [0, 1])
    perfect = sample_sparse_depth(pts, K, w2c, depth, alpha, visible=vis)
    scaled = sample_sparse_depth(pts, K, w2c, depth * 1.1, alpha, visible=vis)
    res = add_geo_avg(pooled_depth_metrics({"scaled": [scaled], "perfect": [perfect]}), baseline="scaled")
    assert res["perfect"]["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert res["scaled"]["abs_rel"] == pytest.approx(0.1)
    assert res["perfect"]["num_points"] == res["scaled"]["num_points"] > 40
    assert res["perfect"]["geo_avg"] == pytest.approx(5 / 8)
