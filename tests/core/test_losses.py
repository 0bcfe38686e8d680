from __future__ import annotations

import pytest
import torch

import v2g


def _smooth_l1(x: float, beta: float = 1.0) -> float:
    return 0.5 * x * x / beta if abs(x) < beta else abs(x) - 0.5 * beta


class TestV2GLoss:
    def test_known_value(self):
        student = torch.zeros(1, 2, 1, 3, dtype=torch.float64)
        teacher = torch.tensor([[[[0.5, 2.0, 0.0]], [[0.0, 0.0, 3.0]]]], dtype=torch.float64)
        weight = torch.tensor([[[[1.0, 0.5, 0.0]]]], dtype=torch.float64)
        rho = [(_smooth_l1(0.5) + 0) / 2, (_smooth_l1(2.0) + 0) / 2, (_smooth_l1(0.0) + _smooth_l1(3.0)) / 2]
        expected = (1.0 * rho[0] + 0.5 * rho[1]) / 1.5
        assert v2g.v2g_loss(student, teacher, weight).item() == pytest.approx(expected)

    def test_identical_flows_give_zero_and_masked_errors_do_not_count(self):
        flow = torch.randn(2, 2, 4, 5)
        weight = torch.rand(2, 1, 4, 5)
        assert v2g.v2g_loss(flow, flow, weight).item() == 0.0
        other = flow.clone()
        other[..., 0, 0] = float("nan")
        weight[..., 0, 0] = 0.0
        assert v2g.v2g_loss(flow, other, weight).item() == 0.0

    def test_all_invalid_is_a_differentiable_zero(self):
        student = torch.randn(1, 2, 4, 4, requires_grad=True)
        loss = v2g.v2g_loss(student, torch.full((1, 2, 4, 4), float("nan")), torch.zeros(1, 1, 4, 4))
        loss.backward()
        assert loss.item() == 0.0 and torch.equal(student.grad, torch.zeros_like(student))

    def test_reliability_weight(self):
        conf = torch.tensor([[[[0.5, 1.0, 0.8]]]])
        w = v2g.reliability_weight(
            torch.tensor([[[[True, True, False]]]]), torch.tensor([[[[True, False, True]]]]), conf
        )
        assert torch.allclose(w, torch.tensor([[[[0.5**1.5, 0.0, 0.0]]]]))

    def test_gradcheck_float64(self):
        torch.manual_seed(0)
        student = torch.randn(1, 2, 3, 4, dtype=torch.float64)
        teacher = torch.randn(1, 2, 3, 4, dtype=torch.float64) * 2
        diff = student - teacher
        student = torch.where((diff.abs() - 1.0).abs() < 0.1, student + 0.3, student)  # keep off the kink
        weight = torch.rand(1, 1, 3, 4, dtype=torch.float64)
        torch.autograd.gradcheck(lambda s: v2g.v2g_loss(s, teacher, weight), (student.requires_grad_(),))

    def test_errors(self):
        with pytest.raises(v2g.ShapeError, match="student"):
            v2g.v2g_loss(torch.zeros(1, 3, 2, 2), torch.zeros(1, 2, 2, 2), torch.zeros(1, 1, 2, 2))
        with pytest.raises(v2g.ShapeError, match="share batch and size"):
            v2g.v2g_loss(torch.zeros(1, 2, 2, 2), torch.zeros(1, 2, 2, 3), torch.zeros(1, 1, 2, 2))
        with pytest.raises(v2g.ConfigError, match="beta > 0"):
            v2g.v2g_loss(torch.zeros(1, 2, 2, 2), torch.zeros(1, 2, 2, 2), torch.zeros(1, 1, 2, 2), beta=0)


def test_negative_or_nonfinite_weights_are_refused():
    flow = torch.zeros(1, 2, 4, 5)
    weight = torch.ones(1, 1, 4, 5)
    weight[0, 0, 1, 1] = -0.5
    with pytest.raises(v2g.InputError, match=r"weight >= 0.*minimum -0.5.*clamp_min\(0\)"):
        v2g.v2g_loss(flow, flow, weight)
    weight[0, 0, 1, 1] = float("nan")
    with pytest.raises(v2g.InputError, match="1 non-finite"):
        v2g.v2g_loss(flow, flow, weight)
