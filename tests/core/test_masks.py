from __future__ import annotations

import math

import pytest
import torch

import v2g


def _constant(flow_x: float, flow_y: float, h: int = 40, w: int = 50) -> torch.Tensor:
    return torch.tensor([flow_x, flow_y]).view(1, 2, 1, 1).expand(1, 2, h, w).clone()


class TestTeacherReliability:
    def test_consistent_translation_is_valid_where_it_stays_inside(self):
        fw, bw = _constant(3.0, 0.0), _constant(-3.0, 0.0)
        valid, conf = v2g.teacher_reliability(fw, bw)
        assert valid[..., :47].all() and not valid[..., 47:].any()  # u + 3 >= 50 leaves the image
        expected = math.exp(-3.0 / 192.0)  # e = 0, magnitude 3 px
        assert torch.allclose(conf[valid], torch.tensor(expected))
        assert (conf[~valid] == 0).all()

    def test_known_cycle_error(self):
        fw, bw = _constant(2.0, 0.0), _constant(-2.0, 0.5)  # cycle error 0.5 px everywhere
        valid, conf = v2g.teacher_reliability(fw, bw)
        short = 40.0
        expected = math.exp(-0.5 / (0.02 * short)) * math.exp(-2.0 / 192.0)
        assert torch.allclose(conf[valid], torch.tensor(expected), atol=1e-6)
        err, inside = v2g.forward_backward_cycle_error(fw, bw)
        assert torch.allclose(err[inside], torch.tensor(0.5))

    def test_cycle_limit_is_8_percent_of_the_short_side(self):
        # with the confidence minimum switched off, only the hard cycle limit 0.08 * 40 = 3.2 px remains
        for e, ok in ((3.1, True), (3.3, False)):
            valid, _ = v2g.teacher_reliability(_constant(1.0, 0.0), _constant(-1.0, e), min_confidence=0.0)
            assert bool(valid[..., :10].all()) is ok

    def test_magnitude_limit(self):
        h, w = 40, 400
        for mag, ok in ((95.0, True), (97.0, False)):
            valid, _ = v2g.teacher_reliability(
                _constant(mag, 0.0, h, w), _constant(-mag, 0.0, h, w), min_confidence=0.0
            )
            assert bool(valid[..., :100].all()) is ok

    def test_minimum_confidence(self):
        # exp(-e / 0.8) = 0.4 at e = 0.8 ln 2.5 = 0.733 (magnitude term ~1 for 0.1 px)
        for e, ok in ((0.70, True), (0.76, False)):
            valid, conf = v2g.teacher_reliability(_constant(0.1, 0.0), _constant(-0.1, e))
            assert bool(valid[..., 5:10, 5:10].all()) is ok
            if ok:
                assert conf[valid].min() >= 0.4

    def test_occlusion_like_disagreement_is_invalid(self):
        fw = _constant(4.0, 0.0)
        bw = _constant(-4.0, 0.0)
        bw[..., 20:, :] = 6.0  # the backward flow disagrees in the lower half
        valid, _ = v2g.teacher_reliability(fw, bw)
        assert not valid[..., 22:, :].any() and valid[..., :18, :40].all()

    def test_non_finite_flows_are_invalid(self):
        fw, bw = _constant(1.0, 0.0), _constant(-1.0, 0.0)
        fw[..., 3, 3] = float("nan")
        bw[..., 10, 10] = float("inf")
        valid, conf = v2g.teacher_reliability(fw, bw)
        assert not valid[..., 3, 3].any() and not valid[..., 10, 9].any() and torch.isfinite(conf).all()

    def test_errors(self):
        with pytest.raises(v2g.ShapeError, match=r"\(B, 2, H, W\)"):
            v2g.teacher_reliability(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4))
        with pytest.raises(
            v2g.ShapeError, match="teacher_reliability: expected flow_fw and flow_bw of the same shape"
        ):
            v2g.teacher_reliability(torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 5))
        with pytest.raises(v2g.ConfigError, match="max_flow > 0"):
            v2g.teacher_reliability(torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4), max_flow=0)


def test_border_pixels_of_a_consistent_flow_have_zero_cycle_error():
    fw = torch.zeros(1, 2, 10, 14)
    fw[:, 0] = 0.3
    error, inside = v2g.forward_backward_cycle_error(fw, -fw)
    assert inside.all()  # the last column lands at 13.8 < 14
    assert float(error.max()) < 1e-6
    target = v2g.pixel_grid(10, 14) + fw
    zero_padded = (fw + v2g.sample_at(-fw, target, padding="zeros"))[:, 0]
    assert float(zero_padded[..., 13].abs().min()) > 0.05  # zero padding blends the edge's back flow with 0
